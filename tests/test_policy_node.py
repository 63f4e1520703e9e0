"""One policy node against forged traffic on the mission's topics (their QoS): bad states and
backgrounds are refused (a WARN line, a counter on /diagnostics) and change nothing, the
genuine state that follows is answered as the same policy answers it in-process, and the
waypoint is re-sent until then."""
import os
import signal
import subprocess
import time

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from mission_harness import Observer

from smog_common import keystore, qos, topics
from smog_common.convert import map_msg, map_values, points
from smog_common.grid import Grid
from smog_common.secure import hand_driven
from smog_msgs.msg import GlobalState, PollutionMap, Waypoint
from smog_planner.planners.policies import make_policy
from smog_planner.planners.team_view import view_from_state

ROOT = os.path.join(os.path.dirname(__file__), '..')
POLICY = os.path.join(ROOT, 'ros2_ws', 'install', 'smog_planner', 'lib', 'smog_planner',
                      'policy')
GRID = Grid()
IDS = ['drone_0', 'drone_1', 'drone_2']
STAMP = GlobalState().header.stamp
X_B = np.linspace(20.0, 120.0, GRID.n)


def state_msg(episode, step, cells, budgets, grid=GRID, x_a=None, done=None, **fields):
    active = fields.pop('active', [True] * len(cells))
    x_a = np.linspace(10.0, 100.0, grid.n) + step if x_a is None else x_a
    return GlobalState(episode=episode, step=step, drone_ids=IDS,
                       positions=points(grid.centre(np.array(cells)), 2.0), budgets=budgets,
                       active=active, analysis=map_msg(grid, x_a, STAMP),
                       variance=map_msg(grid, np.full(grid.n, 9.0 / (step + 1)), STAMP,
                                        'variance', 'ppm^2'),
                       done=not any(active) if done is None else done, **fields)


def expected_action(states):
    """drone_0's answer to the last of states (all of one episode, in order)."""
    s = states[-1]
    cells = [GRID.cell_of(p.x, p.y) for p in s.positions]
    observed = [GRID.cell_of(p.x, p.y) for m in states for p in m.positions]
    view = view_from_state(GRID, s.episode, s.step, cells, s.budgets, s.active,
                           map_values(s.analysis), map_values(s.variance), x_b=X_B,
                           observed_cells=observed)
    policy = make_policy('greedy_variance_per_m', alpha=0.3, delta=0.014, v0=0.0)
    return int(policy.joint_actions(view)[0])


def _counters(observer):
    out = {}
    for d in observer.get('/diagnostics'):
        for status in d.status:
            if status.name == 'policy drone_0':
                out = {kv.key: int(kv.value) for kv in status.values}
    return out


def test_forged_states_and_backgrounds_are_refused_and_the_genuine_state_answered(tmp_path):
    observer = Observer(1, [('/drone_0/waypoint', Waypoint, qos.OBSERVER),
                            ('/diagnostics', DiagnosticArray, qos.OBSERVER_VOLATILE)],
                        name='policy_probe', repeats=True)
    node = observer.node
    keys = str(tmp_path / 'keystore')
    keystore.create(keys, 3)
    # Hand-driven: this test publishes the states, as the assimilator (its key signs).
    centre = rclpy.create_node('assimilator')
    signed = hand_driven(centre, keys)
    state_pub = signed.publisher(GlobalState, topics.GLOBAL_STATE, qos.EVENTS)
    background_pub = signed.publisher(PollutionMap, topics.BACKGROUND, qos.LATEST)
    stranger = node.create_publisher(GlobalState, topics.GLOBAL_STATE, qos.EVENTS)
    log = open(tmp_path / 'policy.log', 'w+')
    policy = subprocess.Popen([POLICY, '--ros-args', '-r', '__ns:=/drone_0', '-p',
                               'resend_s:=0.2', '-p', f'keystore:={keys}'],
                              stdout=log, stderr=subprocess.STDOUT)
    try:
        observer.wait_for(lambda o: node.count_subscribers(topics.GLOBAL_STATE) and
                          node.count_subscribers(topics.BACKGROUND), 60, 'the policy node')
        background_pub.publish(map_msg(GRID, X_B, STAMP))
        s0 = state_msg(0, 0, [0, 45, 99], [2000.0] * 3)
        state_pub.publish(s0)
        observer.wait_for(lambda o: o.get('/drone_0/waypoint'), 30, 'the answer to state 0')

        for bad in (map_msg(Grid(5, 5), np.ones(25), STAMP),                   # another grid
                    map_msg(GRID, np.where(np.arange(GRID.n) == 7, np.nan, 1.0), STAMP),
                    map_msg(GRID, np.full(GRID.n, -1.0), STAMP)):
            background_pub.publish(bad)
            time.sleep(0.3)                  # latched, depth 1: one at a time
        off_map = state_msg(0, 1, [1, 46, 98], [1950.0] * 3)
        off_map.positions[0].x = 1e6
        forged = [
            state_msg(0, 1, [0, 45, 99], [2000.0] * 3, done=True),             # done, flying
            state_msg(0, 1, [1, 46, 98], [1950.0] * 3,
                      x_a=np.where(np.arange(GRID.n) == 3, np.nan, 1.0)),      # NaN analysis
            state_msg(0, 1, [1, 46, 98], [1950.0] * 2),                        # ragged
            off_map,
            state_msg(0, 2, [1, 46, 98], [1950.0] * 3),                        # a step ahead
            state_msg(1, 0, [0, 45, 99], [2000.0] * 3),                        # 0 not done
            state_msg(0, 0, [0, 45, 99], [2000.0] * 3, x_a=np.ones(GRID.n)),   # conflict
            state_msg(0, 1, [1, 46, 98], [1950.0] * 3, grid=Grid(100, 1000)),  # 10^5 cells
            state_msg(0, 0, [0, 45, 99], [2000.0] * 3),                        # duplicate
            s0,                        # as it was: a replay, older than the states since
        ]
        for m in forged:
            state_pub.publish(m)
        # A stranger's plausible state 1, unsigned: refused before its content is read.
        stranger.publish(state_msg(0, 1, [0, 45, 99], [1950.0] * 3))
        first = observer.get('/drone_0/waypoint')[0]
        observer.wait_for(lambda o: len(o.get('/drone_0/waypoint')) >= 3, 10, 're-sends')

        s1 = state_msg(0, 1, [1, 46, 98], [1950.0] * 3)
        state_pub.publish(s1)
        observer.wait_for(lambda o: any(w.step == 2 for w in o.get('/drone_0/waypoint')), 30,
                          'the answer to state 1')
        observer.wait_for(lambda o: _counters(o).get('invalid', 0) >= 7, 10, 'the counters')
        observer.wait_for(lambda o: _counters(o).get('unauthenticated', 0) >= 1, 10,
                          'the stranger\'s refusal')
    finally:
        policy.send_signal(signal.SIGINT)
        try:
            policy.wait(20)
        finally:
            policy.kill()
            centre.destroy_node()   # transient-local: no replays to later tests
            node.destroy_publisher(stranger)
            observer.close()
    log.seek(0)
    output = log.read()
    assert policy.returncode == 0 and 'Traceback' not in output, output[-4000:]

    waypoints = observer.get('/drone_0/waypoint')
    assert {(w.episode, w.step) for w in waypoints} == {(0, 1), (0, 2)}
    again = [w for w in waypoints if w.step == 1]
    assert len(again) >= 3 and all(w == first for w in again)    # re-sent as it was
    assert not first.land and first.cell == expected_action([s0])
    answer = [w for w in waypoints if w.step == 2]
    assert {(w.land, w.cell) for w in answer} == {(False, expected_action([s0, s1]))}

    counts = _counters(observer)
    assert counts['invalid'] >= 7, counts      # 3 backgrounds, 4 states
    assert (counts['future'], counts['conflict'], counts['oversize']) == (2, 1, 1), counts
    assert counts['duplicate'] >= 1 and counts['resent'] >= 2, counts
    for kind in ('invalid', 'future', 'conflict', 'oversize'):
        assert f'refused ({kind})' in output, (kind, output[-4000:])
    assert 'refused (duplicate)' not in output      # routine: DEBUG
