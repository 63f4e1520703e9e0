"""A fleet in one process (composition): for each drone i of `--drones N`, its simulated drone
/drone_i/drone and its policy /drone_i/policy, all in one executor.

    ros2 run smog_bringup fleet --drones 32 --ros-args --params-file drone.yaml \\
        --params-file policy.yaml -p mode:=greedy_variance_per_m

The launch file runs it for fleet:=composed (and fleet:=auto above 8 drones). One process per
node loads Python, numpy, scipy and torch 2N times, and Jazzy has no Python component
container (rclcpp_components hosts C++ nodes only), so this process hosts the same node classes
under the same names, topics, parameters and keys: nothing on the graph can tell.

Every hosted node takes this process's parameter files and -p values, as ros2 launch gives a
process's parameters to each of its nodes ('/**'), and declares only its own (the drone's and
the policy's shared names, seed, security, keystore and resend_s, mean the same). Remappings
are left out: the launcher's __node and __ns would rename every node of the process.
"""
import argparse
import sys

from rclpy.experimental import EventsExecutor
from rclpy.utilities import remove_ros_args

from smog_common.mission import drone_ids
from smog_common.spin import run_nodes
from smog_drone_sim.drone_node import DroneNode
from smog_planner.planners.shared import SharedPolicies
from smog_planner.policy_node import PolicyNode

# ROS arguments followed by a value (rcl_arguments.c); the remaps among them are dropped.
_WITH_VALUE = {'-p', '--param', '--params-file', '-r', '--remap', '--log-level', '-e',
               '--enclave', '--log-config-file', '--log-file-name'}
_REMAP = {'-r', '--remap'}


def node_arguments(argv: list[str]) -> list[str]:
    """The ROS arguments of a command line that each hosted node takes: all of them but the
    remappings, as one --ros-args block."""
    out, inside, skip = [], False, False
    for i, word in enumerate(argv):
        if skip:
            skip = False
            continue
        if word == '--ros-args':
            inside = True
        elif word == '--':
            inside = False
        elif inside:
            if word in _REMAP:
                skip = True
            else:
                out.append(word)
                if word in _WITH_VALUE and i + 1 < len(argv):
                    out.append(argv[i + 1])
                    skip = True
    return ['--ros-args', *out]


def fleet(n_drones: int, argv: list[str]) -> list:
    """The 2 n_drones nodes of the fleet, each with `argv`'s parameters."""
    options = dict(cli_args=node_arguments(argv), use_global_arguments=False)
    policies = SharedPolicies()   # the team's plan, once a slot for all its policy nodes
    nodes = []
    for drone in drone_ids(n_drones):
        nodes += [DroneNode(namespace=f'/{drone}', **options),
                  PolicyNode(policies, namespace=f'/{drone}', **options)]
    return nodes


def main(args=None):
    argv = sys.argv if args is None else args
    parser = argparse.ArgumentParser(prog='fleet', description='Drones and their policies, '
                                     'drone_0 .. drone_{N-1}, in one process.')
    parser.add_argument('--drones', type=int, required=True, metavar='N',
                        help='fleet size (>= 1)')
    options = parser.parse_args(remove_ros_args(argv)[1:])
    if options.drones < 1:
        parser.error(f'--drones must be >= 1, got {options.drones}')
    run_nodes(lambda: fleet(options.drones, argv), 'fleet', argv, EventsExecutor)


if __name__ == '__main__':
    main()
