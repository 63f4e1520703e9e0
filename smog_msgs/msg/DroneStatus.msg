# Health of one drone's link and autopilot, published by the drone or MAVLink bridge node.

uint8 LINK_UNKNOWN=0
uint8 LINK_OK=1
uint8 LINK_DEGRADED=2
uint8 LINK_LOST=3

# stamp: time of the report; frame_id: the map frame ("map").
std_msgs/Header header

# Who sent it, proven (Auth.msg): checked by every receiver before anything else.
Auth auth

# The drone's name, e.g. "drone_0".
string drone_id

# One of LINK_*: LINK_LOST once no heartbeat arrived within the node's timeout.
uint8 link_state

# Seconds since the last heartbeat from the vehicle (0 for the simulated drone).
float64 seconds_since_heartbeat

# Autopilot flight mode name, e.g. "GUIDED", "LAND", or "SIM" for the simulated drone.
string flight_mode

# True while the motors are armed.
bool armed

# Battery voltage in volts, NaN if unknown.
float32 battery_voltage

# Battery remaining, 0..1, NaN if unknown.
float32 battery_remaining

# Current position, map frame, ENU, metres.
geometry_msgs/Point position
