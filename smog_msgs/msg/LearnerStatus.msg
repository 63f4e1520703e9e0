# One drone's online C51 learner (policy node, mode train), after each slot it learned from.

# stamp: time of the slot; frame_id: unused.
std_msgs/Header header

# The drone whose learner this is.
string drone_id

# The episode and slot of the latest transition.
uint32 episode
uint32 step

# Transitions learned from (env steps) and C51 updates done, over all sessions.
uint64 env_step
uint64 train_step

# Exploration rate of the latest action.
float64 epsilon

# C51 cross-entropy of the latest update (NaN before the first).
float64 loss

# The drone's undiscounted return in the last finished training episode (NaN before one).
float64 last_return

# Path of the latest checkpoint written ("" before the first).
string checkpoint
