# Parameters of the policy node (smog_planner), generated from smog_planner.params.PolicyParams
# by `make params`: edit the class, not this file.
/**:
  ros__parameters:
    drone_id: ""                 # "" = the last namespace component
    mode: greedy_variance_per_m  # greedy_variance_per_m (variance reduction per metre, the best on the default mission: docs/results), rollout_variance (greedy per metre looking ahead, rollout.py), greedy (C51 from checkpoint), random, lawnmower, greedy_variance, train (online C51 training, online.py)
    checkpoint: ""               # C51 checkpoint file, required by mode greedy
    n_drones: 3                  # the mission's fleet size: mode greedy refuses at start a checkpoint made for another (0 = not checked)
    grid_width: 10               # cells of the mission's grid west to east (a field file's grid must be it): mode greedy refuses at start a fixed-action checkpoint made for another grid
    grid_height: 10              # cells of the mission's grid south to north
    resolution: 50.0             # m between neighbouring cell centres (the cell size)
    seed: 0                      # the mission seed: joint random choices are drawn from (seed, episode, step)
    epsilon: 0.0                 # exploration of the greedy policy
    alpha: 0.3                   # greedy_variance*: the BLUE model the assimilator uses
    delta: 0.014                 # greedy_variance*: correlation decay, 1/m
    v0: 0.0                      # greedy_variance*: observation-error variance, ppm^2
    horizon: 10                  # rollout_variance: slots each simulated future lasts, this one included (0 = until every budget is spent)
    candidates: 16               # rollout_variance: a drone's moves scored by rollout, its best by greedy per metre's score (0 = every legal move)
    device: cpu                  # cpu or cuda
    preset: quick                # train: the C51 settings of this offline-trainer preset (quick, paper, cells, cells_quick: drones choose in turn, from their teammates' waypoints)
    run_dir: ""                  # train: checkpoints go to <run_dir>/<drone_id>/, TensorBoard scalars to <run_dir>/tb/<drone_id>; a restarted node resumes there
    checkpoint_every: 1000       # train: env steps between checkpoints (also one before every evaluation block)
    init_checkpoint: ""          # train: start from this C51 checkpoint (its row for this drone) instead of fresh weights
    budget: 2000.0               # train: the mission's budget per drone, m (the support of the atoms for GT rewards)
    bias: over                   # train: the assimilator's bias (the support of the atoms)
    scheme: difference           # train: the assimilator's reward scheme (the support)
    threads: 1                   # train: torch intra-op threads
    security: true               # sign every protocol message and take only messages that prove their sender (docs/security.md); false: none is signed or checked
    keystore: ""                 # the mission keystore (python -m smog_common.keystore create DIR --drones N); '' = $SMOG_KEYSTORE
    resend_s: 1.0                # s between re-sends of the latest waypoint until a newer state is accepted (at-least-once delivery); 0 = never re-send
    max_cells: 1000000           # the largest map accepted before the grid is known (a bigger message is refused unread); then the grid bounds them
