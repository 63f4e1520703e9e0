"""The planners: what a team of drones sees (TeamView) and the policies that map it to a joint
action: the grid posterior they score cells with, random navigation, the lawnmower, the
greedy variance planners and their rollout look-ahead, the learned C51 policy, the
per-action cell features of DA-IQL-Cells, and policies shared by the drones' nodes."""
