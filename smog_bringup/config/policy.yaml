# Parameters of the policy node (smog_planner), generated from smog_planner.params.PolicyParams
# by `make params`: edit the class, not this file.
/**:
  ros__parameters:
    drone_id: ""           # "" = the last namespace component
    mode: greedy_variance  # greedy (C51 from checkpoint), random, lawnmower, greedy_variance, greedy_variance_per_m (variance reduction per metre)
    checkpoint: ""         # C51 checkpoint file, required by mode greedy
    seed: 0                # the mission seed: joint random choices are drawn from (seed, episode, step)
    epsilon: 0.0           # exploration of the greedy policy
    alpha: 0.3             # greedy_variance*: the BLUE model the assimilator uses
    delta: 0.014           # greedy_variance*: correlation decay, 1/m
    v0: 0.0                # greedy_variance*: observation-error variance, ppm^2
    device: cpu            # cpu or cuda
