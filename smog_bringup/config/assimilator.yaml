# Parameters of the assimilator node (smog_assimilator), generated from smog_assimilator.params.AssimilatorParams
# by `make params`: edit the class, not this file.
assimilator:
  ros__parameters:
    n_drones: 3                # fleet size; drones are drone_0 ...
    budgets: [2000.0]          # m of flight per drone: one value for all, or one per drone
    episodes: 1                # episodes to run, then exit 0 (0 = no limit); training episodes when eval_every > 0; ignored when steps is set
    steps: 0                   # stop once this many training slots are done (0 = by episodes)
    eval_every: 0              # online training: an evaluation block every this many training steps, and first and last (0 = no evaluation)
    eval_episodes: 10          # episodes per evaluation block (held-out start cells)
    eval_seed: 0               # evaluation episodes start as SmogParallelEnv.reset(seed=s), s = eval_seed, eval_seed + 1, ...
    run_dir: ""                # write the learning curve (curve.csv, curve.png) and the parameters here ("" = nowhere)
    seed: 0                    # background seed and random start cells (the stream of SmogParallelEnv.reset(seed))
    start_cells: [-1]          # [-1] = random distinct cells each episode; else one cell per drone
    fields: sim                # provider of x_b and the truth (entry point group smog.fields; sim = the simulator)
    scenario: ""               # truth field: "" = FFT07 trial-28 surrogate, fft07:wind_from=DEG, plume:train|heldout:K (benchmark family), or a CSV/npz field file
    background: ""             # x_b: "" = made from the scenario (alpha, delta, bias, K, seed), else a field file
    next_scenario: ""          # a changed plume: from episode switch_episode on, the truth and the x_b made from it ("" = none)
    switch_episode: 0          # the first episode of next_scenario
    grid_width: 10             # cells of the mission's grid west to east (a field file's grid must be it)
    grid_height: 10            # cells of the mission's grid south to north
    resolution: 50.0           # m between neighbouring cell centres (the cell size)
    alpha: 0.3                 # background-error slope: sigma = alpha x_b (BLUE and generated backgrounds)
    delta: 0.014               # 1/m, error correlation exp(-delta d): 0.50 between 50 m neighbours
    bias: over                 # the background's error sign the DA reward assumes: over, under, none
    K: 1                       # simulations averaged into a generated background
    v0: 0.0                    # observation-error variance, ppm^2
    scheme: difference         # equal_split, difference, gt_equal_split, gt_difference (GT = uses the truth)
    silence_s: 10.0            # a drone not heard of (observation or status) for this long is marked lost
    slot_timeout_s: 120.0      # a drone that has not reported this long after its slot opened (heartbeats or not) is skipped for the slot: longer than the longest flight plus hover
    max_missed: 3              # a drone skipped this many slots in a row is lost for the episode
    ppm_max: 10000.0           # readings above this are refused as implausible: the sensor's range, ppm
    max_ppm_per_m: 100.0       # readings changing faster than this between a drone's two cells are refused as implausible, ppm/m (0 = no limit; the steepest benchmark plume: 9.9)
    security: true             # sign every protocol message and take only messages that prove their sender (docs/security.md); false: none is signed or checked
    keystore: ""               # the mission keystore (python -m smog_common.keystore create DIR --drones N); '' = $SMOG_KEYSTORE
    resend_s: 1.0              # while a slot waits, publish the background, the episode start and the last state again this often (at-least-once); 0 = never
    journal: ""                # append every accepted observation and decision here (fsync per slot); a restarted assimilator rebuilds its state from it ("" = none)
    altitude_m: 2.0            # z of published positions and maps
    diagnostics_period_s: 1.0  # period of /diagnostics
    linger_s: 1.0              # after the last episode, keep publishing this long, then exit
    summary_path: ""           # write the per-episode summaries as JSON here
    viewers: 0                 # extra global-state subscribers (recorders, viewers) episode 0 waits for
    startup_timeout_s: 60.0    # episode 0 starts after this long even if the fleet is incomplete (with a warning); recovered from the journal, silence is judged once the whole fleet is heard or this long after the start
