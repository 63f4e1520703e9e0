"""mavlink_bridge flies a real ArduPilot Copter SITL as /drone_0, driven by any rclpy node:
an EpisodeStart and Waypoints in, Observations from the vehicle's own positions out."""
import math
import os
import shutil
import subprocess
import tempfile
import time

import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from sitl import Sitl, find_binary, free_instances

from smog_common import keystore, qos
from smog_common.grid import Grid
from smog_common.secure import hand_driven
from smog_msgs.msg import DroneStatus, EpisodeStart, Observation, Waypoint

BINARY, WHY = find_binary()
# SITL instances of one worker at a time (make test's workers: tools/run_tests.sh)
pytestmark = [pytest.mark.skipif(BINARY is None, reason=f'no ArduPilot SITL: {WHY}'),
              pytest.mark.xdist_group('sitl')]
EXE = os.path.join(os.environ.get('COLCON_PREFIX_PATH', '').split(':')[0] or 'ros2_ws/install',
                   'smog_drone_sim', 'lib', 'smog_drone_sim', 'mavlink_bridge')
RADIUS = 2.0


def _spin_until(executor, predicate, timeout, what):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
        if predicate():
            return
    raise AssertionError(f'timed out after {timeout} s waiting for {what}')


class Driver:
    """Any rclpy node: publishes the episode start and waypoints, records what comes back."""

    def __init__(self, sitl, *params):
        self.keys = tempfile.mkdtemp(prefix='smog_keys_')
        keystore.create(os.path.join(self.keys, 'k'), 1)
        keys = os.path.join(self.keys, 'k')
        self.bridge = subprocess.Popen(
            # Named as in a mission: the keystore's identity of drone_0's vehicle node.
            [EXE, '--ros-args', '-r', '__ns:=/drone_0', '-r', '__node:=drone',
             '-p', f'connection:={sitl.url()}',
             '-p', f'arrival_radius_m:={RADIUS}', '-p', 'speed_m_s:=10.0',
             '-p', f'keystore:={keys}', *[a for p in params for a in ('-p', p)]],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        if not rclpy.ok():
            rclpy.init()
        self.node = rclpy.create_node(f'bridge_driver_{os.getpid()}')
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.obs, self.status = [], []
        self.node.create_subscription(Observation, '/drone_0/observation', self.obs.append,
                                      qos.EVENTS)
        self.node.create_subscription(DroneStatus, '/drone_0/status', self.status.append,
                                      qos.STATUS)
        # This driver speaks for the mission: as the assimilator and as drone_0's policy.
        self.centre = rclpy.create_node('assimilator')
        self.policy = rclpy.create_node('policy', namespace='/drone_0')
        self.start = hand_driven(self.centre, keys).publisher(
            EpisodeStart, '/smog/episode_start', qos.LATEST)
        self.wp = hand_driven(self.policy, keys).publisher(Waypoint, '/drone_0/waypoint',
                                                           qos.EVENTS)

    def until(self, predicate, timeout, what):
        _spin_until(self.executor, predicate, timeout, what)

    def spin_for(self, seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.05)

    def close(self) -> str:
        self.bridge.terminate()
        out = self.bridge.communicate(timeout=20)[0]
        self.executor.shutdown()
        for node in (self.node, self.centre, self.policy):
            node.destroy_node()
        shutil.rmtree(self.keys, ignore_errors=True)
        return out


def test_bridge_flies_sitl_from_episode_start_and_waypoints():
    (instance,) = free_instances(1)
    with Sitl(instance, speedup=10) as sitl:
        d = Driver(sitl)
        executor, obs, status, start, wp = d.executor, d.obs, d.status, d.start, d.wp
        bridge = d.bridge
        try:
            _spin_until(executor, lambda: any(s.link_state == DroneStatus.LINK_OK
                                              for s in status), 30, 'the link')
            # The home is the centre of cell 0; start one cell east, then fly north and east.
            start.publish(EpisodeStart(episode=0, drone_ids=['drone_0'], start_cells=[1],
                                       budgets=[500.0]))
            plan = [11, 12]
            for step, cell in enumerate(plan, start=1):
                _spin_until(executor, lambda s=step: len(obs) >= s, 90, f'observation {step - 1}')
                wp.publish(Waypoint(drone_id='drone_0', episode=0, step=step, cell=cell))
            _spin_until(executor, lambda: len(obs) >= 3, 90, 'the last observation')
            wp.publish(Waypoint(drone_id='drone_0', episode=0, step=3, land=True))
            _spin_until(executor, lambda: len(obs) >= 4, 30, 'the landing report')
            _spin_until(executor, lambda: not status[-1].armed, 60, 'disarmed after landing')
        finally:
            out = d.close()
        grid = Grid()
        assert [o.cell for o in obs[:3]] == [1, 11, 12] and obs[3].landed, out
        for o in obs[:3]:
            cx, cy = grid.centre(o.cell)
            # Reported positions, never targets: close to the centre but not exactly on it.
            assert math.hypot(o.position.x - cx, o.position.y - cy) <= RADIUS, out
            assert 0 <= o.ppm < 1e4
        budgets = [o.budget_remaining for o in obs]
        assert budgets[0] == 500.0  # the flight to the start cell is free
        legs = -np.diff(budgets[:3])
        assert np.all(legs >= 50.0 - 2 * RADIUS) and np.all(legs <= 50.0 * 1.3), (legs, out)
        assert budgets[3] == budgets[2] and math.isnan(obs[3].ppm)
        assert any(s.flight_mode == 'GUIDED' and s.armed for s in status)
        assert bridge.returncode in (0, -15), out


def test_link_cut_is_reported_and_the_flight_resumes():
    """SIGSTOP the autopilot past heartbeat_timeout_s: status says LOST (so the assimilator
    stops counting the drone as heard), no reading is made up, and with on_link_return
    resume the slot completes once the link is back."""
    (instance,) = free_instances(1)
    with Sitl(instance, speedup=10) as sitl:
        d = Driver(sitl, 'heartbeat_timeout_s:=1.0')
        try:
            d.until(lambda: any(s.link_state == DroneStatus.LINK_OK for s in d.status), 30,
                    'the link')
            d.start.publish(EpisodeStart(episode=0, drone_ids=['drone_0'], start_cells=[1],
                                         budgets=[500.0]))
            d.until(lambda: len(d.obs) >= 1, 90, 'the start reading')
            d.wp.publish(Waypoint(drone_id='drone_0', episode=0, step=1, cell=41))
            sitl.pause()
            try:
                d.until(lambda: d.status[-1].link_state == DroneStatus.LINK_LOST, 10,
                        'link lost in the status')
                d.spin_for(1.0)
                assert len(d.obs) == 1  # nothing invented while the vehicle is silent
            finally:
                sitl.resume()
            d.until(lambda: len(d.obs) >= 2, 60, 'the reading after the link came back')
            d.until(lambda: d.status[-1].link_state == DroneStatus.LINK_OK, 10, 'link ok')
        finally:
            out = d.close()
    assert d.obs[1].cell == 41 and not d.obs[1].landed, out
    assert 'link lost' in out and 'link back: resume' in out, out
