# One drone's sensing at the end of a slot (paper III.A: move, hover, sense).
# Keyed by (episode, step, drone_id): the assimilator ignores duplicates and rejects
# stale or future keys.

# stamp: time of the reading; frame_id: the map frame ("map").
std_msgs/Header header

# Who sent it, proven (Auth.msg): checked by every receiver before anything else.
Auth auth

# The drone's name, e.g. "drone_0".
string drone_id

# Episode number, counting from 0.
uint32 episode

# Slot number within the episode: 0 is the sensing at the start cells.
uint32 step

# Where the reading was taken, map frame, ENU, metres.
geometry_msgs/Point position

# Grid cell of the reading (row * width + col).
uint32 cell

# Measured concentration, parts per million.
float64 ppm

# Flight budget left after this slot's move, metres of flight (paper eq. 3: cost = distance).
float64 budget_remaining

# True once the drone has landed: its budget cannot pay any move; it reports no more readings.
bool landed
