# Starts an episode: where each drone begins and with how much budget. Step 0 of the
# episode is the sensing at these start cells.

# stamp: time of the start; frame_id: the map frame ("map").
std_msgs/Header header

# Who sent it, proven (Auth.msg): checked by every receiver before anything else.
Auth auth

# Episode number, counting from 0.
uint32 episode

# Drone names, parallel to start_cells and budgets.
string[] drone_ids

# Start grid cell per drone (row * width + col).
uint32[] start_cells

# Initial flight budget per drone, metres (B_max of the paper).
float64[] budgets

# True for an evaluation episode of online training: the learners fly greedily from fixed
# held-out start cells and learn nothing from it. False for every other episode.
bool evaluation
