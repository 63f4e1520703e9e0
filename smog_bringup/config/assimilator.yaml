# Parameters of the assimilator node. Defaults are the paper's mission (3 drones, 2000 m).
assimilator:
  ros__parameters:
    n_drones: 3
    budgets: [2000.0]       # m of flight per drone; one value for all, or one per drone
    episodes: 1             # then exit 0; 0 = run until stopped
    seed: 0                 # background seed and random start cells
    start_cells: [-1]       # [-1] = random distinct cells per episode; else one cell per drone
    scenario: ""            # "" = FFT07 trial-28 surrogate; else a field file (truth)
    fields: sim             # provider of x_b (and the truth): the simulator; a plugin name (entry point smog.fields)
    background: ""          # "" = made from the scenario's truth (alpha, delta, bias, K, seed); else a field file
    alpha: 0.3              # background-error std slope: sigma = alpha * x_b
    delta: 0.014            # 1/m, error correlation exp(-delta d): 0.50 between 50 m neighbours
    bias: over              # over | under | none: the background's error sign the DA reward assumes
    K: 1                    # simulations averaged into a generated background
    v0: 0.0                 # observation-error variance, ppm^2
    scheme: difference      # equal_split | difference | gt_equal_split | gt_difference
    silence_s: 10.0         # a drone not heard of for this long is marked lost
    altitude_m: 2.0         # z of published positions and maps
    diagnostics_period_s: 1.0
    linger_s: 1.0           # after the last episode, keep publishing this long, then exit
    summary_path: ""        # write per-episode summaries as JSON here
    viewers: 0              # extra global-state subscribers (recorders, viewers) to wait for
    startup_timeout_s: 60.0 # start episode 0 after this long even if the fleet is incomplete
