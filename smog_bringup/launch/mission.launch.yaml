# smog mission: the assimilator, and per drone a simulator and a policy.
#
# A standard ROS 2 Jazzy YAML launch file; the same file runs with
#   ros2 launch smog_bringup mission.launch.yaml n_drones:=4     (a full ROS 2 install)
#   python -m smog_bringup.launch_main n_drones:=4                (here: smog_bringup/launcher.py)
# Add --show-args to list the arguments, or (ours only) --dry-run for the command lines.
#
# Jazzy's launch has no loop action (for/for_each came after Jazzy), so each drone is a group
# enabled while its index is below n_drones. The two nodes are written once, in the first
# group (YAML anchors &drone and &policy); every group only sets its drone_id.
launch:
- arg:
    name: n_drones
    default: '3'
    description: Number of drones; each is a simulator and a policy
    choice: [{value: '1'}, {value: '2'}, {value: '3'}, {value: '4'},
             {value: '5'}, {value: '6'}, {value: '7'}, {value: '8'}]
- arg:
    name: mode
    default: greedy_variance
    description: 'Policy of every drone: greedy_variance, random, lawnmower, or greedy (C51, needs checkpoint)'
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
    name: alpha
    default: '0.3'
    description: Background-error slope (sigma = alpha x_b) of BLUE, for the assimilator and greedy_variance
- arg:
    name: delta
    default: '0.014'
    description: Background-error correlation decay per metre, for the assimilator and greedy_variance
- arg:
    name: viewers
    default: '0'
    description: Extra global-state subscribers (recorders, viewers) episode 0 waits for

# Parameter values made of substitutions are typed by YAML rules: "'$(var x)'" keeps a string
# a string (mode:=1, a numeric checkpoint name), float() keeps a double a double (time_scale:=1).
- node:
    pkg: smog_assimilator
    exec: assimilator
    name: assimilator
    namespace: /
    output: screen
    on_exit: shutdown    # ROS 2's "required": the mission ends when the assimilator does
    param:
    - from: $(find-pkg-share smog_bringup)/config/assimilator.yaml
    - {name: n_drones, value: $(var n_drones)}
    - {name: episodes, value: $(var episodes)}
    - {name: seed, value: $(var seed)}
    - {name: silence_s, value: "$(eval 'float($(var silence_s))')"}
    - {name: viewers, value: $(var viewers)}
    - {name: alpha, value: "$(eval 'float($(var alpha))')"}
    - {name: delta, value: "$(eval 'float($(var delta))')"}

- group:
    if: "$(eval '$(var n_drones) > 0')"
    children:
    - let: {name: drone_id, value: drone_0}
    - push-ros-namespace: {namespace: $(var drone_id)}
    - node: &drone
        pkg: smog_drone_sim
        exec: drone
        name: drone
        exec_name: $(var drone_id)_sim
        output: screen
        param:
        - from: $(find-pkg-share smog_bringup)/config/drone.yaml
        - {name: drone_id, value: $(var drone_id)}
        - {name: time_scale, value: "$(eval 'float($(var time_scale))')"}
        - {name: seed, value: $(var seed)}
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
        - {name: checkpoint, value: "'$(var checkpoint)'"}
        - {name: seed, value: $(var seed)}

- group:
    if: "$(eval '$(var n_drones) > 1')"
    children:
    - let: {name: drone_id, value: drone_1}
    - push-ros-namespace: {namespace: $(var drone_id)}
    - node: *drone
    - node: *policy

- group:
    if: "$(eval '$(var n_drones) > 2')"
    children:
    - let: {name: drone_id, value: drone_2}
    - push-ros-namespace: {namespace: $(var drone_id)}
    - node: *drone
    - node: *policy

- group:
    if: "$(eval '$(var n_drones) > 3')"
    children:
    - let: {name: drone_id, value: drone_3}
    - push-ros-namespace: {namespace: $(var drone_id)}
    - node: *drone
    - node: *policy

- group:
    if: "$(eval '$(var n_drones) > 4')"
    children:
    - let: {name: drone_id, value: drone_4}
    - push-ros-namespace: {namespace: $(var drone_id)}
    - node: *drone
    - node: *policy

- group:
    if: "$(eval '$(var n_drones) > 5')"
    children:
    - let: {name: drone_id, value: drone_5}
    - push-ros-namespace: {namespace: $(var drone_id)}
    - node: *drone
    - node: *policy

- group:
    if: "$(eval '$(var n_drones) > 6')"
    children:
    - let: {name: drone_id, value: drone_6}
    - push-ros-namespace: {namespace: $(var drone_id)}
    - node: *drone
    - node: *policy

- group:
    if: "$(eval '$(var n_drones) > 7')"
    children:
    - let: {name: drone_id, value: drone_7}
    - push-ros-namespace: {namespace: $(var drone_id)}
    - node: *drone
    - node: *policy
