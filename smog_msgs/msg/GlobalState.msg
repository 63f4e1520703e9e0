# The shared global state s_t = (p_t, b_t, x_a_t) of paper III.B, published by the
# assimilator after each slot's analysis. Arrays are parallel, one entry per drone.

# stamp: time of the analysis; frame_id: the map frame ("map").
std_msgs/Header header

# Who sent it, proven (Auth.msg): checked by every receiver before anything else.
Auth auth

# Episode number, counting from 0.
uint32 episode

# Slot number: 0 after the start-cell sensing, t after slot t.
uint32 step

# Drone names, e.g. ["drone_0", "drone_1", "drone_2"].
string[] drone_ids

# Drone positions, map frame, ENU, metres.
geometry_msgs/Point[] positions

# Remaining flight budget per drone, metres.
float64[] budgets

# False for a drone that has landed or was marked lost.
bool[] active

# True for a drone the assimilator marked lost (silent, a dead link, or too many missed
# slots): it is inactive but did not land by itself.
bool[] lost

# The analysis x_a_t (ppm).
PollutionMap analysis

# Its posterior error variance diag(B - K H B) (ppm^2).
PollutionMap variance

# True when every drone has landed or is lost: the episode is over.
bool done
