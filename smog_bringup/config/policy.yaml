# Parameters of every policy node (the wildcard matches any namespace /drone_<i>).
/**:
  ros__parameters:
    drone_id: ""            # "" = the last namespace component
    mode: greedy_variance   # greedy (C51 from checkpoint) | random | lawnmower | greedy_variance
    checkpoint: ""          # C51 checkpoint file, required by mode greedy
    seed: 0                 # the mission seed: joint random choices are drawn from (seed, episode, step)
    epsilon: 0.0            # exploration of the greedy policy
    alpha: 0.3              # greedy_variance: the BLUE model the assimilator uses
    delta: 0.014
    v0: 0.0
    device: cpu             # cpu | cuda
