"""The installed drone and mavlink_bridge executables: a bad parameter is one FATAL line and
exit 1 at once; a forged landing is re-sent, byte for byte, until a newer episode starts."""
import math
import os
import subprocess
import time

import pytest

PREFIX = os.environ.get('COLCON_PREFIX_PATH', '').split(':')[0] or 'ros2_ws/install'


def _exe(name):
    path = os.path.join(PREFIX, 'smog_drone_sim', 'lib', 'smog_drone_sim', name)
    if not os.access(path, os.X_OK):
        pytest.skip(f'{path} is not installed (bash tools/setup.sh)')
    return path


@pytest.mark.parametrize('exe, param, reason', [
    ('drone', 'time_scale:=-1.0', 'time_scale must be >= 0, got -1.0'),
    ('drone', 'scenario:=/no/such/field.csv', 'No such file'),
    ('drone', 'next_scenario:=plume:x', "scenario 'plume:x'"),
    ('drone', 'seed:=abc', "parameter 'seed'"),
    ('mavlink_bridge', 'connection:=bogus:url', "unknown scheme 'bogus'"),
    ('mavlink_bridge', 'sensor:=nope', "no sensor source 'nope'"),
    ('drone', "keystore:=''", 'security is on and no keystore is given (parameter keystore, '
     'or $SMOG_KEYSTORE): make one with python -m smog_common.keystore create'),
    ('drone', 'keystore:=/no/such/keys', "keystore '/no/such/keys' is not usable for "
     '/drone_0/drone: keystore \'/no/such/keys\' does not exist'),
])
def test_a_bad_parameter_is_one_fatal_line_and_exit_1(exe, param, reason):
    env = {k: v for k, v in os.environ.items() if k != 'SMOG_KEYSTORE'}
    r = subprocess.run([_exe(exe), '--ros-args', '-r', '__ns:=/drone_0', '-p', param],
                       capture_output=True, text=True, timeout=60, env=env)
    lines = (r.stdout + r.stderr).strip().splitlines()
    assert r.returncode == 1, lines
    assert len(lines) == 1 and lines[0].startswith('[FATAL] [') and reason in lines[0], lines


def test_a_forged_landing_is_resent_until_a_newer_episode_starts(tmp_path):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.serialization import serialize_message

    from smog_common import keystore, qos
    from smog_common.secure import hand_driven
    from smog_msgs.msg import EpisodeStart, Observation, Waypoint

    keys = str(tmp_path / 'keystore')
    keystore.create(keys, 1)
    drone = subprocess.Popen([_exe('drone'), '--ros-args', '-r', '__ns:=/drone_0',
                              '-p', 'resend_s:=1.0', '-p', f'keystore:={keys}'],
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    context = rclpy.Context()  # its own: other tests of this process share the default one
    rclpy.init(context=context)
    try:
        node = rclpy.create_node(f'forger_{os.getpid()}', context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        got = []  # (arrival time, key, serialised message, message)
        node.create_subscription(
            Observation, '/drone_0/observation',
            lambda m: got.append((time.monotonic(), (m.episode, m.step), serialize_message(m),
                                  m)), qos.EVENTS)
        # Hand-driven, as the assimilator and drone_0's policy: their keys sign.
        centre = rclpy.create_node('assimilator', context=context)
        policy = rclpy.create_node('policy', namespace='/drone_0', context=context)
        start = hand_driven(centre, keys).publisher(EpisodeStart, '/smog/episode_start',
                                                    qos.LATEST)
        wp = hand_driven(policy, keys).publisher(Waypoint, '/drone_0/waypoint', qos.EVENTS)

        def spin_until(predicate, timeout, what):
            deadline = time.monotonic() + timeout
            while not predicate():
                assert time.monotonic() < deadline, f'no {what} in {timeout} s'
                executor.spin_once(timeout_sec=0.02)

        def of(key):
            return [g for g in got if g[1] == key]

        spin_until(lambda: wp.get_subscription_count() and start.get_subscription_count(),
                   30, 'drone')
        start.publish(EpisodeStart(episode=0, drone_ids=['drone_0'], start_cells=[10],
                                   budgets=[500.0]))
        spin_until(lambda: of((0, 0)), 10, 'start reading')
        wp.publish(Waypoint(drone_id='drone_0', episode=0, step=1, land=True))  # forged
        spin_until(lambda: len(of((0, 1))) >= 2, 5, 'periodic re-send')
        t_resent = of((0, 1))[-1][0]
        # The policy's own waypoint 1: refused (it would displace the landing), and the
        # landing is re-sent at once, not a period later.
        wp.publish(Waypoint(drone_id='drone_0', episode=0, step=1, cell=11))
        spin_until(lambda: len(of((0, 1))) >= 3, 5, 'immediate re-send')
        assert of((0, 1))[-1][0] - t_resent < 0.6
        start.publish(EpisodeStart(episode=1, drone_ids=['drone_0'], start_cells=[20],
                                   budgets=[500.0]))
        spin_until(lambda: len(of((1, 0))) >= 2, 5, 'the new start reading, re-sent')
        t_new = of((1, 0))[0][0]
        landings = of((0, 1))
        assert len({g[2] for g in landings}) == 1, 'a re-send differs from the reading'
        assert all(g[0] <= t_new for g in landings), 'the landing outlived its episode'
        m = landings[0][3]
        assert m.landed and math.isnan(m.ppm) and (m.cell, m.budget_remaining) == (10, 500.0)
        for n in (node, centre, policy):
            n.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
        drone.send_signal(2)
        out = drone.communicate(timeout=20)[0]
    assert drone.returncode == 0, out
