"""The learners: the paper's independent C51 learners (stacked networks, their config and
checkpoint file), the multi-agent replay buffer, the per-step learning schedule shared by the
offline trainer and online training in the policy node, the offline trainer with its command
line (`python -m smog_planner.learning.train_cli`, `make train`), its run files, plots,
resumable state and evaluation episodes, and the factory the node builds its learner with."""
