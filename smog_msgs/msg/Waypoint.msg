# A policy's decision for one drone and one slot: fly to a cell, or land.
# Keyed by (episode, step, drone_id).

# stamp: decision time; frame_id: the map frame ("map").
std_msgs/Header header

# Who sent it, proven (Auth.msg): checked by every receiver before anything else.
Auth auth

# The drone this waypoint is for, e.g. "drone_0".
string drone_id

# Episode number, counting from 0.
uint32 episode

# Slot this move belongs to (>= 1; the observation that answers it carries the same step).
uint32 step

# Target grid cell (row * width + col); ignored when land is true.
uint32 cell

# True: land now (the paper's dummy action once the budget cannot pay a move).
bool land
