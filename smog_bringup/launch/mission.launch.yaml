# smog mission: the assimilator, the views, and per drone a vehicle and a policy. The vehicle is
# the simulated `drone` (vehicle:=sim) or an ArduPilot SITL instance flown by `mavlink_bridge`
# (vehicle:=sitl).
#
# A standard ROS 2 Jazzy YAML launch file; the same file runs with
#   ros2 launch smog_bringup mission.launch.yaml n_drones:=4     (a full ROS 2 install)
#   make mission ARGS="n_drones:=4"                                (here: smog_bringup/launcher/)
# Add --show-args to list the arguments, or (ours only) --dry-run for the command lines.
#
# Jazzy's launch has no loop action (for/for_each came after Jazzy), so each drone is a group
# enabled while its index is below n_drones. Its nodes are written once, in the first group
# (YAML anchors &drone, &sitl, &bridge, &policy); every group only sets drone_id and index.
# A fleet of any size runs composed instead: smog_bringup's fleet hosts the same drone and
# policy nodes in one process (the last node below).
launch:
- arg:
    name: n_drones
    default: '3'
    description: Number of drones; each is a simulator and a policy (over 8, composed by fleet:=auto)
- arg:
    name: fleet
    default: auto
    description: 'How the drones and policies run: processes (a process per node, up to 8 drones), composed (all in one process, any number; vehicle:=sim), auto (processes up to 8 drones, else composed)'
    choice: [{value: auto}, {value: processes}, {value: composed}]
- arg:
    name: mode
    default: greedy_variance_per_m
    description: 'Policy of every drone: greedy_variance_per_m (variance reduction per metre flown; the best on the default mission, docs/results), rollout_variance (greedy per metre looking ahead), greedy_variance, random, lawnmower, greedy (C51, needs checkpoint), or train (online C51 training)'
- arg:
    name: checkpoint
    default: ''
    description: C51 checkpoint the policies load ('' for none)
- arg:
    name: time_scale
    default: '0.0'
    description: Simulated seconds per wall-clock second; 0.0 runs as fast as possible
- arg:
    name: episodes
    default: '1'
    description: Episodes the assimilator runs; the mission ends after the last
- arg:
    name: seed
    default: '0'
    description: The mission seed, of the assimilator, the drones and the policies
- arg:
    name: silence_s
    default: '10.0'
    description: Seconds without news after which the assimilator marks a drone lost
- arg:
    name: slot_timeout_s
    default: '120.0'
    description: Seconds a drone has to report a slot (heartbeats or not) before the slot goes on without it
- arg:
    name: journal
    default: ''
    description: "The assimilator's journal file: every accepted observation, fsync'd per slot; a restarted assimilator (respawned on a crash) goes on from it"
- arg:
    name: alpha
    default: '0.3'
    description: Background-error slope (sigma = alpha x_b) of BLUE, for the assimilator and greedy_variance
- arg:
    name: delta
    default: '0.014'
    description: Background-error correlation decay per metre, for the assimilator and greedy_variance
- arg:
    name: horizon
    default: '10'
    description: 'rollout_variance: slots each simulated future lasts, this one included (0 = until every budget is spent)'
- arg:
    name: candidates
    default: '16'
    description: 'rollout_variance: moves per drone scored by rollout, the best by greedy per metre (0 = all)'
- arg:
    name: viewers
    default: '0'
    description: Extra global-state subscribers (recorders, viewers) episode 0 waits for
- arg:
    name: vehicle
    default: sim
    description: 'Every drone''s vehicle: sim (the simulated drone) or sitl (ArduPilot SITL + mavlink_bridge)'
    choice: [{value: sim}, {value: sitl}]
- arg:
    name: budget
    default: '2000.0'
    description: Flight budget B_max of every drone, m
- arg:
    name: sitl_binary
    default: ''
    description: "vehicle:=sitl: the arducopter SITL binary ('' = $SMOG_SITL_BINARY, else arducopter on PATH)"
- arg:
    name: sitl_speedup
    default: '10'
    description: 'vehicle:=sitl: simulated seconds per wall-clock second'
- arg:
    name: sitl_instance_base
    default: '0'
    description: 'vehicle:=sitl: drone i is SITL instance base + i (TCP 5760 + 10 (base + i))'
- arg:
    name: map_origin
    default: '[-35.363261,149.16523,584.0]'
    description: 'vehicle:=sitl: the map''s SW corner [lat,lon,alt] shared by every bridge; drone i starts at the centre of cell i'
- arg:
    name: scenario
    default: ''
    description: "The truth field: '' = the FFT07 trial-28 surrogate, 'fft07:wind_from=DEG' = it under another wind, 'plume:train|heldout:K' = a plume of the benchmark family, else a field file (assimilator and simulated sensors)"
- arg:
    name: next_scenario
    default: ''
    description: "A changed plume: the truth (and the x_b made from it) from episode switch_episode on ('' = none; same forms as scenario)"
- arg:
    name: switch_episode
    default: '0'
    description: The first episode of next_scenario
- arg:
    name: grid_width
    default: '10'
    description: "The mission's grid: cells west to east (the scenario is made on it; a field file's grid must be it)"
- arg:
    name: grid_height
    default: '10'
    description: "The mission's grid: cells south to north"
- arg:
    name: resolution
    default: '50.0'
    description: "The mission's grid: m between neighbouring cell centres (the map is grid_width x grid_height cells of this size, its SW corner at map_origin)"
- arg:
    name: steps
    default: '0'
    description: 'Stop once this many training slots are done (0: stop after episodes)'
- arg:
    name: eval_every
    default: '-1'
    description: 'An evaluation block (greedy, held-out start cells) every this many training steps, first and last (0: none; -1: 1000 in mode train, else none)'
- arg:
    name: eval_episodes
    default: '10'
    description: Episodes of one evaluation block
- arg:
    name: run_dir
    default: ''
    description: "mode train: the run's folder (checkpoints per drone, TensorBoard, curve.csv/png, parameters)"
- arg:
    name: preset
    default: quick
    description: 'mode train: the C51 settings of this offline-trainer preset (quick, paper, cells, cells_quick)'
- arg:
    name: scheme
    default: difference
    description: 'The team reward split (credit assignment): equal_split, difference, difference_bounded (the cells presets train on it), gt_equal_split, gt_difference'
- arg:
    name: checkpoint_every
    default: '1000'
    description: 'mode train: steps between checkpoints'
- arg:
    name: init_checkpoint
    default: ''
    description: 'mode train: start from this C51 checkpoint instead of fresh weights'
- arg:
    name: views
    default: 'true'
    description: "Publish the maps, drones and tracks as standard messages for RViz and Foxglove (/smog/view/*; the views node)"
    choice: [{value: 'true'}, {value: 'false'}]
- arg:
    name: security
    default: 'true'
    description: "Sign every protocol message and take only messages that prove their sender (docs/security.md); false: none is signed or checked, and any node on the network can steer the mission"
    choice: [{value: 'true'}, {value: 'false'}]
- arg:
    name: keystore
    default: $(env SMOG_KEYSTORE '')
    description: "The mission keystore (python -m smog_common.keystore create DIR --drones N); '' with security: smog's launcher makes a fresh one for the launch"

- let:
    name: composed
    value: "$(eval '\"$(var fleet)\" == \"composed\" or (\"$(var fleet)\" == \"auto\" and $(var n_drones) > 8)')"

# Parameter values made of substitutions are typed by YAML rules: "'$(var x)'" keeps a string
# a string (mode:=1, a numeric checkpoint name), float() keeps a double a double (time_scale:=1).
- node:
    pkg: smog_assimilator
    exec: assimilator
    name: assimilator
    namespace: /
    output: screen
    on_exit: shutdown    # ROS 2's "required": the mission ends when the assimilator does
    respawn: "$(eval '\"$(var journal)\" != \"\"')"   # a crash: back up from the journal
    respawn_max_retries: 3
    param:
    - from: $(find-pkg-share smog_bringup)/config/assimilator.yaml
    - {name: n_drones, value: $(var n_drones)}
    - {name: budgets, value: "$(eval '[float($(var budget))]')"}
    - {name: scheme, value: "'$(var scheme)'"}
    - {name: episodes, value: $(var episodes)}
    - {name: steps, value: $(var steps)}
    - name: eval_every
      value: $(eval '$(var eval_every) if $(var eval_every) >= 0 else (1000 if "$(var mode)" == "train" else 0)')
    - {name: eval_episodes, value: $(var eval_episodes)}
    - {name: run_dir, value: "'$(var run_dir)'"}
    - {name: scenario, value: "'$(var scenario)'"}
    - {name: next_scenario, value: "'$(var next_scenario)'"}
    - {name: switch_episode, value: $(var switch_episode)}
    - {name: grid_width, value: $(var grid_width)}
    - {name: grid_height, value: $(var grid_height)}
    - {name: resolution, value: "$(eval 'float($(var resolution))')"}
    - {name: seed, value: $(var seed)}
    - {name: silence_s, value: "$(eval 'float($(var silence_s))')"}
    - {name: slot_timeout_s, value: "$(eval 'float($(var slot_timeout_s))')"}
    - {name: journal, value: "'$(var journal)'"}
    - {name: viewers, value: $(var viewers)}
    - {name: alpha, value: "$(eval 'float($(var alpha))')"}
    - {name: delta, value: "$(eval 'float($(var delta))')"}
    - {name: security, value: $(var security)}
    - {name: keystore, value: "'$(var keystore)'"}

# Standard-message views for RViz and Foxglove (smog_bringup/views_node.py); views:=false drops it.
- node:
    if: $(var views)
    pkg: smog_bringup
    exec: views
    name: views
    namespace: /
    output: screen
    param:
    - {name: n_drones, value: $(var n_drones)}
    - {name: security, value: $(var security)}
    - {name: keystore, value: "'$(var keystore)'"}

- group:
    if: "$(eval '$(var n_drones) > 0 and not $(var composed)')"
    children:
    - let: {name: drone_id, value: drone_0}
    - let: {name: drone_index, value: '0'}
    - push-ros-namespace: {namespace: $(var drone_id)}
    - node: &drone
        if: "$(eval '\"$(var vehicle)\" == \"sim\"')"
        pkg: smog_drone_sim
        exec: drone
        name: drone
        exec_name: $(var drone_id)_sim
        output: screen
        param:
        - from: $(find-pkg-share smog_bringup)/config/drone.yaml
        - {name: drone_id, value: $(var drone_id)}
        - {name: time_scale, value: "$(eval 'float($(var time_scale))')"}
        - {name: scenario, value: "'$(var scenario)'"}
        - {name: next_scenario, value: "'$(var next_scenario)'"}
        - {name: switch_episode, value: $(var switch_episode)}
        - {name: grid_width, value: $(var grid_width)}
        - {name: grid_height, value: $(var grid_height)}
        - {name: resolution, value: "$(eval 'float($(var resolution))')"}
        - {name: seed, value: $(var seed)}
        - {name: security, value: $(var security)}
        - {name: keystore, value: "'$(var keystore)'"}
    - executable: &sitl
        if: "$(eval '\"$(var vehicle)\" == \"sitl\"')"
        cmd: >-
          $(find-pkg-prefix smog_drone_sim)/lib/smog_drone_sim/sitl
          --instance $(eval '$(var sitl_instance_base) + $(var drone_index)')
          --home-cell $(var drone_index) --speedup $(var sitl_speedup)
          --map-origin $(var map_origin) --binary=$(var sitl_binary)
          --grid-width $(var grid_width) --grid-height $(var grid_height) --resolution $(var resolution)
        name: $(var drone_id)_sitl
        output: log
    - node: &bridge
        if: "$(eval '\"$(var vehicle)\" == \"sitl\"')"
        pkg: smog_drone_sim
        exec: mavlink_bridge
        name: drone
        exec_name: $(var drone_id)_bridge
        output: screen
        param:
        - from: $(find-pkg-share smog_bringup)/config/mavlink_bridge.yaml
        - {name: drone_id, value: $(var drone_id)}
        - {name: connection, value: "tcp:127.0.0.1:$(eval '5760 + 10 * ($(var sitl_instance_base) + $(var drone_index))')"}
        - {name: altitude_m, value: "$(eval '10.0 + 3.0 * $(var drone_index)')"}  # apart in height
        - {name: map_origin, value: $(var map_origin)}
        - {name: scenario, value: "'$(var scenario)'"}
        - {name: grid_width, value: $(var grid_width)}
        - {name: grid_height, value: $(var grid_height)}
        - {name: resolution, value: "$(eval 'float($(var resolution))')"}
        - {name: seed, value: $(var seed)}
        - {name: security, value: $(var security)}
        - {name: keystore, value: "'$(var keystore)'"}
    - node: &policy
        pkg: smog_planner
        exec: policy
        on_exit: shutdown  # a drone without a policy would stall every slot: end the mission
        name: policy
        exec_name: $(var drone_id)_policy
        output: screen
        param:
        - from: $(find-pkg-share smog_bringup)/config/policy.yaml
        - {name: drone_id, value: $(var drone_id)}
        - {name: mode, value: "'$(var mode)'"}
        - {name: alpha, value: "$(eval 'float($(var alpha))')"}
        - {name: delta, value: "$(eval 'float($(var delta))')"}
        - {name: horizon, value: $(var horizon)}
        - {name: candidates, value: $(var candidates)}
        - {name: checkpoint, value: "'$(var checkpoint)'"}
        - {name: n_drones, value: $(var n_drones)}
        - {name: grid_width, value: $(var grid_width)}
        - {name: grid_height, value: $(var grid_height)}
        - {name: resolution, value: "$(eval 'float($(var resolution))')"}
        - {name: seed, value: $(var seed)}
        - {name: budget, value: "$(eval 'float($(var budget))')"}
        - {name: preset, value: "'$(var preset)'"}
        - {name: scheme, value: "'$(var scheme)'"}
        - {name: run_dir, value: "'$(var run_dir)'"}
        - {name: checkpoint_every, value: $(var checkpoint_every)}
        - {name: init_checkpoint, value: "'$(var init_checkpoint)'"}
        - {name: security, value: $(var security)}
        - {name: keystore, value: "'$(var keystore)'"}

- group:
    if: "$(eval '$(var n_drones) > 1 and not $(var composed)')"
    children:
    - let: {name: drone_id, value: drone_1}
    - let: {name: drone_index, value: '1'}
    - push-ros-namespace: {namespace: $(var drone_id)}
    - node: *drone
    - executable: *sitl
    - node: *bridge
    - node: *policy

- group:
    if: "$(eval '$(var n_drones) > 2 and not $(var composed)')"
    children:
    - let: {name: drone_id, value: drone_2}
    - let: {name: drone_index, value: '2'}
    - push-ros-namespace: {namespace: $(var drone_id)}
    - node: *drone
    - executable: *sitl
    - node: *bridge
    - node: *policy

- group:
    if: "$(eval '$(var n_drones) > 3 and not $(var composed)')"
    children:
    - let: {name: drone_id, value: drone_3}
    - let: {name: drone_index, value: '3'}
    - push-ros-namespace: {namespace: $(var drone_id)}
    - node: *drone
    - executable: *sitl
    - node: *bridge
    - node: *policy

- group:
    if: "$(eval '$(var n_drones) > 4 and not $(var composed)')"
    children:
    - let: {name: drone_id, value: drone_4}
    - let: {name: drone_index, value: '4'}
    - push-ros-namespace: {namespace: $(var drone_id)}
    - node: *drone
    - executable: *sitl
    - node: *bridge
    - node: *policy

- group:
    if: "$(eval '$(var n_drones) > 5 and not $(var composed)')"
    children:
    - let: {name: drone_id, value: drone_5}
    - let: {name: drone_index, value: '5'}
    - push-ros-namespace: {namespace: $(var drone_id)}
    - node: *drone
    - executable: *sitl
    - node: *bridge
    - node: *policy

- group:
    if: "$(eval '$(var n_drones) > 6 and not $(var composed)')"
    children:
    - let: {name: drone_id, value: drone_6}
    - let: {name: drone_index, value: '6'}
    - push-ros-namespace: {namespace: $(var drone_id)}
    - node: *drone
    - executable: *sitl
    - node: *bridge
    - node: *policy

- group:
    if: "$(eval '$(var n_drones) > 7 and not $(var composed)')"
    children:
    - let: {name: drone_id, value: drone_7}
    - let: {name: drone_index, value: '7'}
    - push-ros-namespace: {namespace: $(var drone_id)}
    - node: *drone
    - executable: *sitl
    - node: *bridge
    - node: *policy

# fleet:=composed: every drone's simulator and policy in one process (smog_bringup/fleet_node.py),
# with the parameters of both nodes above (each hosted node declares its own).
- node:
    if: "$(eval '$(var composed) and \"$(var vehicle)\" == \"sim\"')"
    pkg: smog_bringup
    exec: fleet
    exec_name: fleet
    args: --drones $(var n_drones)
    output: screen
    on_exit: shutdown  # its policies: a drone without one would stall every slot
    param:
    - from: $(find-pkg-share smog_bringup)/config/drone.yaml
    - from: $(find-pkg-share smog_bringup)/config/policy.yaml
    - {name: time_scale, value: "$(eval 'float($(var time_scale))')"}
    - {name: scenario, value: "'$(var scenario)'"}
    - {name: next_scenario, value: "'$(var next_scenario)'"}
    - {name: switch_episode, value: $(var switch_episode)}
    - {name: grid_width, value: $(var grid_width)}
    - {name: grid_height, value: $(var grid_height)}
    - {name: resolution, value: "$(eval 'float($(var resolution))')"}
    - {name: mode, value: "'$(var mode)'"}
    - {name: alpha, value: "$(eval 'float($(var alpha))')"}
    - {name: delta, value: "$(eval 'float($(var delta))')"}
    - {name: horizon, value: $(var horizon)}
    - {name: candidates, value: $(var candidates)}
    - {name: checkpoint, value: "'$(var checkpoint)'"}
    - {name: n_drones, value: $(var n_drones)}
    - {name: seed, value: $(var seed)}
    - {name: budget, value: "$(eval 'float($(var budget))')"}
    - {name: preset, value: "'$(var preset)'"}
    - {name: scheme, value: "'$(var scheme)'"}
    - {name: run_dir, value: "'$(var run_dir)'"}
    - {name: checkpoint_every, value: $(var checkpoint_every)}
    - {name: init_checkpoint, value: "'$(var init_checkpoint)'"}
    - {name: security, value: $(var security)}
    - {name: keystore, value: "'$(var keystore)'"}
