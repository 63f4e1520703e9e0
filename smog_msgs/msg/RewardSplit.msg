# The team reward of one slot and its split among drones (paper eq. 5, 6, 8, 9).

# stamp: time of the analysis; frame_id: the map frame ("map").
std_msgs/Header header

# Who sent it, proven (Auth.msg): checked by every receiver before anything else.
Auth auth

# Episode number, counting from 0.
uint32 episode

# Slot the reward belongs to (>= 1).
uint32 step

# Credit-assignment scheme: "equal_split", "difference", "gt_equal_split" or "gt_difference".
string scheme

# Team reward R_t: mean(x_a_{t-1} - x_a_t) in ppm for the DA schemes (negated for an
# underestimating background); the dimensionless 1 - MAE(x_t, x_a)/MAE(x_t, x_b) for GT schemes.
float64 team_reward

# Drone names, parallel to rewards.
string[] drone_ids

# Per-drone rewards r_t^i, same unit as team_reward; finished drones get 0.
float64[] rewards
