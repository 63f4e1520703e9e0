"""Reliability and security of the mission over ROS 2 (issue 12): bad and forged input on
every subscribed topic (the table in faults.py), and faults (nodes killed, restarted, stopped,
failing at start-up; loss, duplication and reordering through a relay).

The quick subset of the table always runs; SMOG_FAULTS=full runs all of it (232 rows, about
half an hour: with -o faulthandler_timeout=0). SMOG_FAULTS_TABLE=1 writes the results table to
out/faults/.
"""
from __future__ import annotations

import copy
import math
import os
import signal
import subprocess
import threading
import time

import numpy as np
import pytest
import yaml
from faults import (
    ASSIMILATOR,
    N,
    Recorder,
    Rows,
    clean_run,
    episodes_needed,
    mission_args,
    mission_keys,
    run_cases,
    runs,
    write_table,
)
from faults import profile as fault_profile
from mission_harness import Mission

from smog_bringup.runner import MissionRunner
from smog_common import keystore
from smog_common.auth import Signer, Verifier
from smog_common.convert import map_values
from smog_msgs.msg import Auth, DroneStatus

FULL = os.environ.get('SMOG_FAULTS', '') == 'full'
PAIRS = runs(FULL)
ROWS = Rows()


@pytest.fixture(scope='module', autouse=True)
def table():
    yield
    path = write_table(ROWS.rows, 'faults_full' if FULL else 'faults_quick')
    if path:
        print(f'\nresults table: {path}')


_refs, _outcomes = {}, {}


def reference(config: str, episodes: int):
    """The clean run of a mission configuration, once per module (its longest need); a
    failed one fails every test that needs it, without running again."""
    got = _refs.get(config)
    if isinstance(got, Exception):
        raise AssertionError(f'the clean {config} run failed: {got}')
    if got is None or len(got.episodes) < episodes:
        try:
            _refs[config] = clean_run(config, episodes)
        except Exception as exc:
            _refs[config] = exc
            raise
    return _refs[config]


def outcome(case, mode):
    """Every pair of the case's mission configuration is played at the first request."""
    config = case.mission
    if config not in _outcomes:
        pairs = [(c, m) for c, m in PAIRS if c.mission == config]
        try:
            ref = reference(config, episodes_needed(len(pairs)))
            _outcomes[config] = {(o.case, o.mode): o for o in run_cases(pairs, ref)}
        except BaseException as exc:   # pytest-timeout's too: not played twice
            _outcomes[config] = exc
            raise
        for o in _outcomes[config].values():
            ROWS.add(o.row())
    got = _outcomes[config]
    if isinstance(got, Exception):
        raise AssertionError(f'the {config} cases could not be played: {got}')
    return got[(case.name, mode)]


# The first case of a configuration plays them all (the full table takes half an hour), so
# a configuration's cases share one xdist worker: on two, each would play them all.
@pytest.mark.timeout(3 * 3600 if FULL else 900)
@pytest.mark.parametrize('case,mode', [
    pytest.param(c, m, id=f'{c.name}-{m}', marks=pytest.mark.xdist_group(f'faults-{c.mission}'))
    for c, m in PAIRS])
def test_bad_input_is_refused_and_changes_nothing(case, mode, pytestconfig):
    hang_s = float(pytestconfig.getini('faulthandler_timeout') or 0)
    if FULL and 0 < hang_s < 3 * 3600:   # one test plays the whole table: ~30 min
        pytest.fail(f'the full table runs longer than faulthandler_timeout ({hang_s:g} s, '
                    'pytest.ini), which would end the session: add -o faulthandler_timeout=0')
    o = outcome(case, mode)
    assert o.passed, (f'{case.name} ({mode}) on {case.topic}: ' + '; '.join(o.reasons)
                      + f' [counters of {case.expect[0]!r} moved: {o.deltas}]')


# ============================================================================== faults
def _cmdline(pid):
    with open(f'/proc/{pid}/cmdline', 'rb') as f:
        return [a.decode() for a in f.read().split(b'\0') if a]


def _environ(pid):
    with open(f'/proc/{pid}/environ', 'rb') as f:
        return dict(a.decode().split('=', 1) for a in f.read().split(b'\0') if b'=' in a)


def _node_pid(mission, ns, pkg):
    found = [p for p in mission.children()
             if f'__ns:={ns}' in ' '.join(_cmdline(p)) and pkg in ' '.join(_cmdline(p))]
    assert len(found) == 1, (ns, pkg, found)
    return found[0]


def _assimilator_pid(mission):
    found = [p for p in mission.children() if 'smog_assimilator' in ' '.join(_cmdline(p))]
    assert len(found) == 1, found
    return found[0]


def _final_maps(rec, episode):
    """The final maps of an episode, from a Recorder or a list of (time, GlobalState)."""
    states = rec.states(episode) if isinstance(rec, Recorder) else \
        [s for _, s in rec if s.episode == episode]
    s = next((s for s in states if s.done), None)
    return None if s is None else (map_values(s.analysis), map_values(s.variance))


def _duration(timed, episode):
    """From an episode's first state to its done one, s, of (time, GlobalState) pairs."""
    times = [t for t, s in timed if s.episode == episode]
    done = [t for t, s in timed if s.episode == episode and s.done]
    return done[0] - times[0] if done else math.inf


def _ref_maps(ref, episode):
    s = ref.episodes[episode].final
    return map_values(s.analysis), map_values(s.variance)


def _same(a, b):
    return a is not None and b is not None and all(np.array_equal(x, y) for x, y in zip(a, b))


def _fault_row(name, ok, **figures):
    ROWS.add(dict(case=name, mode='fault', outcome='pass' if ok else 'FAIL', **figures))


def _wait_step(rec, episode, step, timeout, what):
    rec.wait_for(lambda r: any(s.episode > episode or (s.episode == episode and s.step >= step)
                               for s in r.states()), timeout, what)


def test_a_killed_drone_restarted_rejoins(tmp_path):
    """drone_1's process SIGKILLed in episode 1 and started again with the same command line:
    it rejoins (resuming the kill episode from the assimilator's record when it is back in
    time), every later episode is the clean run's, the mission ends 0."""
    ref = reference('plan', 4)
    rec = Recorder(N)
    mission = Mission(**mission_args('plan', 4))
    again = log = None
    out = ''
    t0 = time.monotonic()
    try:
        _wait_step(rec, 1, 1, 60, 'episode 1 step 1')
        pid = _node_pid(mission, '/drone_1', 'smog_drone_sim')
        cmd, env = _cmdline(pid), _environ(pid)
        os.kill(pid, signal.SIGKILL)
        log = open(tmp_path / 'drone_1.log', 'w+')
        again = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT,
                                 start_new_session=True)
        rc = mission.wait(120)
    finally:
        mission.kill()
        if again is not None:
            if again.poll() is None:
                again.send_signal(signal.SIGINT)
            try:
                again.wait(timeout=10)
            except subprocess.TimeoutExpired:
                again.kill()
                again.wait()
            log.seek(0)
            out = log.read()
            log.close()
        rec.close()
    wall = time.monotonic() - t0
    later = [e for e in (2, 3) if _same(_final_maps(rec, e), _ref_maps(ref, e))]
    rejoined = [o for o in rec.get('/drone_1/observation') if o.episode >= 2 and o.step >= 1]
    kill_episode = _same(_final_maps(rec, 1), _ref_maps(ref, 1))
    # Back within silence_s it takes up the assimilator's record and the kill episode goes
    # on as if nothing happened; later, it was lost for that episode (the latched states it
    # resumes from then end with one where it is lost).
    resumed = 'resumed flying from it' in out and 'resumed landed' not in out
    ok = rc == 0 and later == [2, 3] and bool(rejoined) and kill_episode >= resumed
    _fault_row('drone_killed_restarted', ok, rc=rc, finish_s=f'{wall:.1f}',
               reasons=f'later episodes equal: {later}; resumed mid-episode: {resumed}; kill '
                       f'episode equal: {kill_episode}; restarted drone readings in later '
                       f'episodes: {len(rejoined)}')
    assert rc == 0, mission.tail(40)
    assert rejoined, f'the restarted drone_1 never reported again:\n{out[-2000:]}'
    assert later == [2, 3], f'episodes after the restart differ from the clean run: equal {later}'
    assert kill_episode or not resumed, ('resumed mid-episode, but the kill episode differs:\n'
                                         + out[-3000:])


@pytest.fixture
def journal(tmp_path):
    return str(tmp_path / 'assimilator.journal')


def test_the_assimilator_killed_mid_episode_goes_on_from_its_journal(journal):
    """journal:=PATH, respawn in the launch: the assimilator SIGKILLed at episode 1 step 2
    comes back, replays its journal, and the mission ends with the uninterrupted run's maps."""
    ref = reference('plan', 4)
    rec = Recorder(N)
    mission = Mission(**mission_args('plan', 3), journal=journal)
    t0 = time.monotonic()
    try:
        _wait_step(rec, 1, 2, 60, f'episode 1 step 2:\n{mission.tail(20)}')
        pid = _assimilator_pid(mission)
        os.kill(pid, signal.SIGKILL)
        rc = mission.wait(120)
    finally:
        mission.kill()
        rec.close()
    wall = time.monotonic() - t0
    equal = [e for e in range(3) if _same(_final_maps(rec, e), _ref_maps(ref, e))]
    ok = rc == 0 and equal == [0, 1, 2]
    _fault_row('assimilator_killed_journal', ok, rc=rc, finish_s=f'{wall:.1f}',
               reasons=f'episodes equal to the uninterrupted run: {equal}')
    assert rc == 0, mission.tail(40)
    assert equal == [0, 1, 2], f'final maps equal to the uninterrupted run only in {equal}'


SLOT_TIMEOUT_S = 2.0


def test_a_policy_stopped_past_the_slot_timeout_then_resumed():
    """drone_0's policy SIGSTOPped for slot_timeout_s + 3 s in episode 1, then SIGCONTed:
    the slot does not wait for it for ever (drone_1's slots go on), no node dies or is
    replaced, and the mission ends 0."""
    rec = Recorder(N)
    mission = Mission(**mission_args('plan', 3), slot_timeout_s=SLOT_TIMEOUT_S)
    t0 = time.monotonic()
    try:
        _wait_step(rec, 1, 1, 60, f'episode 1 step 1:\n{mission.tail(20)}')
        pids = sorted(mission.children())
        pid = _node_pid(mission, '/drone_0', 'smog_planner')
        os.kill(pid, signal.SIGSTOP)
        at_stop = len(rec.states())
        time.sleep(SLOT_TIMEOUT_S + 3.0)
        during = len(rec.states()) - at_stop
        os.kill(pid, signal.SIGCONT)
        _wait_step(rec, 2, 1, 60, f'episode 2 after the SIGCONT:\n{mission.tail(20)}')
        after = sorted(mission.children())
        rc = mission.wait(120)
    finally:
        mission.kill()
        rec.close()
    wall = time.monotonic() - t0
    died = [x for x in mission.lines if 'process has died' in x]
    ok = rc == 0 and during > 0 and after == pids and not died
    _fault_row('policy_sigstop_sigcont', ok, rc=rc, finish_s=f'{wall:.1f}',
               reasons=f'states published while stopped: {during}; same node pids: '
                       f'{after == pids}; died: {died[:1]}')
    assert rc == 0, mission.tail(40)
    assert not died and after == pids, (died, pids, after)
    assert 'Traceback' not in mission.output, mission.output[-3000:]
    assert during > 0, (f'no global state in the {SLOT_TIMEOUT_S + 3:g} s the policy was '
                        'stopped: the slot waited for it past the slot timeout')


@pytest.mark.parametrize('pauses', [(20.0, 60.0)], ids=['20s_then_60s'])
def test_a_policy_paused_for_long_rejoins_and_the_maps_are_the_clean_runs(pauses):
    """drone_0's policy SIGSTOPped for 20 s in episode 1 and for 60 s in episode 2 (within the
    default slot timeout): each slot waits for it, it answers on SIGCONT, nothing refuses it
    (no name, no graph identity is checked: only signatures), and every episode's maps are
    the clean run's."""
    ref = reference('plan', 4)
    rec = Recorder(N)
    mission = Mission(**mission_args('plan', 4))
    refused = {}
    try:
        pid = None
        for episode, pause in zip((1, 2), pauses):
            _wait_step(rec, episode, 1, 120, f'episode {episode} step 1:\n{mission.tail(20)}')
            pid = pid or _node_pid(mission, '/drone_0', 'smog_planner')
            os.kill(pid, signal.SIGSTOP)
            time.sleep(pause)
            os.kill(pid, signal.SIGCONT)
        rc = mission.wait(time.monotonic() - mission.started + 120)
        time.sleep(1.0)   # the last /diagnostics
        refused = {k: v for k, v in rec.counters(math.inf).get('drone drone_0', {}).items()
                   if k in ('unauthenticated', 'replayed')}
    finally:
        mission.kill()
        rec.close()
    equal = [e for e in range(4) if _same(_final_maps(rec, e), _ref_maps(ref, e))]
    ok = rc == 0 and equal == [0, 1, 2, 3] and not any(refused.values())
    _fault_row('policy_paused_20s_60s', ok, rc=rc,
               reasons=f'episodes equal to the clean run: {equal}; refusals: {refused}')
    assert rc == 0, mission.tail(40)
    assert equal == [0, 1, 2, 3], f'final maps equal to the clean run only in {equal}'
    assert not any(refused.values()), f'the resumed policy was refused: {refused}'


class Flood:
    """A stranger on every protocol topic of the mission for as long as it runs: every
    PERIOD_S, on each topic, a message of the clean run played back, in turn unsigned and
    signed by the same identity of another mission (a replay of that mission's recording)."""

    PERIOD_S = 0.05

    def __init__(self, ref, other_keys: str):
        import rclpy
        from rclpy.serialization import serialize_message
        if not rclpy.ok():
            rclpy.init()
        self.node = rclpy.create_node('flood')
        trust = keystore.load_trust(other_keys)
        signers = {i: Signer(i, trust.mission, keystore.load_private_key(other_keys, i, trust))
                   for i in trust.keys if trust.topics[i]}
        e = ref.episodes[1]
        samples = {'/smog/episode_start': e.start, '/smog/global_state': e.states[1],
                   '/smog/rewards': e.rewards[1], '/smog/background': ref.background,
                   '/smog/analysis': e.states[1].analysis, '/smog/variance': e.states[1].variance}
        for i in range(N):
            samples[f'/drone_{i}/observation'] = e.obs[(i, 1)]
            samples[f'/drone_{i}/waypoint'] = e.waypoints[(i, 1)]
            status = DroneStatus(drone_id=f'drone_{i}', link_state=DroneStatus.LINK_LOST,
                                 flight_mode='SIM', position=e.obs[(i, 1)].position)
            samples[f'/drone_{i}/status'] = status
        self.plan = []   # (publisher, [unsigned copy, other mission's copy])
        for topic, msg in samples.items():
            copies = []
            for sign in (False, True):
                m = copy.deepcopy(msg)
                m.auth = Auth()
                if sign:
                    who = next(i for i, s in trust.topics.items() if topic in s)
                    signers[who].sign(topic, m)
                copies.append(serialize_message(m))   # sent as bytes: the flood's own CPU
            self.plan.append((self.node.create_publisher(type(msg), topic, fault_profile(topic)),
                              copies))
        self.sent, self.stop = 0, threading.Event()
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def run(self):
        k = 0
        while not self.stop.wait(self.PERIOD_S):
            for pub, copies in self.plan:
                pub.publish(copies[k % 2])
                self.sent += 1
            k += 1

    def close(self):
        # The node outlives the publishing thread: never destroyed while it publishes.
        self.stop.set()
        self.thread.join()
        self.node.destroy_node()


def test_a_stranger_flooding_every_topic_changes_nothing(tmp_path):
    """A whole mission beside Flood: every episode's maps are the clean run's, the episodes
    take at most 1.5x the clean run's time, and every node counts the flood as
    unauthenticated (nothing of another mission is accepted)."""
    episodes = 4
    ref = reference('plan', episodes)
    other = str(tmp_path / 'other_mission')
    keystore.create(other, N)
    rec = Recorder(N)
    mission = Mission(**mission_args('plan', episodes))
    flood = None
    try:
        rec.wait_for(lambda r: r.states(0), 120, f'the first state:\n{mission.tail(20)}')
        flood = Flood(ref, other)
        rc = mission.wait(time.monotonic() - mission.started + 180)
        time.sleep(1.0)   # the last /diagnostics
        counters = rec.counters(math.inf)
    finally:
        if flood is not None:
            flood.close()
        mission.kill()
        rec.close()
    # The observer here takes the flood's copies too: only what the mission signed counts.
    check = Verifier(keystore.load_trust(mission_keys()))
    genuine = [(t, s) for t, s in rec.timed('/smog/global_state')
               if check.judge('/smog/global_state', s).accepted]
    equal = [e for e in range(episodes) if _same(_final_maps(genuine, e), _ref_maps(ref, e))]
    flooded = sum(_duration(genuine, e) for e in range(1, episodes))
    clean = sum(ref.episodes[e].duration_s for e in range(1, episodes))
    refusing = {name: c.get('unauthenticated', 0) for name, c in counters.items()
                if 'unauthenticated' in c}
    ok = rc == 0 and equal == list(range(episodes)) and flooded <= 1.5 * clean
    _fault_row('stranger_floods_every_topic', ok, rc=rc, finish_s=f'{flooded:.2f}',
               clean_finish_s=f'{clean:.2f}',
               reasons=f'{flood.sent if flood else 0} sent; episodes equal: {equal}; '
                       f'refused as unauthenticated: {refusing}')
    assert rc == 0, mission.tail(40)
    assert equal == list(range(episodes)), f'final maps equal to the clean run only in {equal}'
    assert flooded <= 1.5 * clean, f'episodes 1-{episodes - 1}: {flooded:.2f} s flooded, ' \
        f'{clean:.2f} s clean'
    for node in (ASSIMILATOR, 'drone drone_0', 'drone drone_1', 'policy drone_0',
                 'policy drone_1'):
        assert refusing.get(node, 0) > 0, (node, refusing)


@pytest.mark.parametrize('name,value,mark', [
    # Out of range: the launcher refuses it before any node starts, once for all the drones.
    ('time_scale', -1.0, 'launch: error: time_scale must be >= 0'),
    # Only the nodes can tell (they read the file): the required assimilator fails at start.
    ('scenario', '/nonexistent/field.csv', 'FATAL')])
def test_a_mission_that_cannot_start_ends_at_once_with_the_reason(name, value, mark):
    t0 = time.monotonic()
    mission = Mission(**mission_args('plan', 1, **{name: value}))
    try:
        rc = mission.wait(60)
    finally:
        mission.kill()
    wall = time.monotonic() - t0
    reason = [x for x in mission.lines if mark in x and str(value) in x]
    _fault_row(f'startup_failure_{name}', rc != 0 and bool(reason) and wall < 30, rc=rc,
               finish_s=f'{wall:.1f}', reasons=(reason or ['no reason printed'])[0][:200])
    assert rc != 0, mission.tail(30)
    assert reason, mission.tail(30)
    if mark.startswith('launch'):
        assert len(reason) == 1, reason
    assert wall < 30, f'{wall:.1f} s to give up'


# ------------------------------------------------------------------- loss, duplication, order
class Relay:
    """Between each drone and the assimilator (observations) and each policy and its drone
    (waypoints): the nodes publish on <topic>_raw (a launch file remapped from the installed
    one), the relay forwards, under the authorized nodes' names, with faults (any of):
      dup      every message sent twice, back to back;
      reorder  a slot's messages of all drones held until all are in (or 0.3 s), then sent in
               the reverse order of arrival;
      loss     drone_0's observation of episode 1 step 2 dropped, once (its first copy)."""

    def __init__(self, faults: str, n: int):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        from smog_common import qos
        from smog_msgs.msg import Observation, Waypoint
        if not rclpy.ok():
            rclpy.init()
        self.faults, self.n, self.lock = set(faults.split('+')), n, threading.Lock()
        self.held, self.sent, self.dropped = {}, 0, 0
        self.nodes, self.pubs = [], {}
        self.executor = SingleThreadedExecutor()
        for i in range(n):
            for leaf, kind, name in (('observation', Observation, 'drone'),
                                     ('waypoint', Waypoint, 'policy')):
                node = rclpy.create_node(name, namespace=f'/drone_{i}')
                topic = f'/drone_{i}/{leaf}'
                self.pubs[topic] = node.create_publisher(kind, topic, qos.EVENTS)
                node.create_subscription(kind, topic + '_raw',
                                         lambda m, t=topic: self.on(t, m), qos.EVENTS)
                self.nodes.append(node)
                self.executor.add_node(node)
        self.timer = self.nodes[0].create_timer(0.05, self.flush)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def on(self, topic, m):
        with self.lock:
            if 'loss' in self.faults and topic == '/drone_0/observation' and m.episode == 1 \
                    and m.step == 2 and not self.dropped:
                self.dropped += 1
                return
            if 'reorder' in self.faults:
                key = (topic.rsplit('/', 1)[1], m.episode, m.step)
                due, items = self.held.setdefault(key, (time.monotonic() + 0.3, []))
                items.append((topic, m))
                if len(items) >= self.n:
                    self.held[key] = (0.0, items)
                self.flush_locked()
                return
            self.forward(topic, m)

    def forward(self, topic, m):
        for _ in range(2 if 'dup' in self.faults else 1):
            self.pubs[topic].publish(m)
            self.sent += 1

    def flush(self):
        with self.lock:
            self.flush_locked()

    def flush_locked(self):
        now = time.monotonic()
        for key in [k for k, (due, _) in self.held.items() if due <= now]:
            _, items = self.held.pop(key)
            for topic, m in reversed(items):
                self.forward(topic, m)

    def close(self):
        self.executor.shutdown()
        self.thread.join(5)
        for node in self.nodes:
            node.destroy_node()


def relayed_launch_file(path) -> str:
    """The installed mission launch file with every drone's observation and every policy's
    waypoint remapped to <topic>_raw."""
    from ament_index_python.packages import get_package_share_directory
    src = os.path.join(get_package_share_directory('smog_bringup'), 'launch',
                       'mission.launch.yaml')
    with open(src) as f:
        doc = yaml.safe_load(f)

    def walk(items):
        for item in items:
            node = item.get('node') if isinstance(item, dict) else None
            if node is not None:
                if node.get('exec') in ('drone', 'mavlink_bridge'):
                    node['remap'] = [{'from': 'observation', 'to': 'observation_raw'}]
                elif node.get('exec') == 'policy':
                    node['remap'] = [{'from': 'waypoint', 'to': 'waypoint_raw'}]
            if isinstance(item, dict) and 'group' in item:
                walk(item['group'].get('children', []))
    doc = copy.deepcopy(doc)
    walk(doc['launch'])
    with open(path, 'w') as f:
        yaml.safe_dump(doc, f, sort_keys=False)
    return str(path)


RELAY_FAULTS = ['dup', 'reorder', 'loss'] if FULL else ['dup+reorder+loss']


@pytest.mark.parametrize('fault', RELAY_FAULTS)
def test_loss_duplication_and_reordering_of_observations_and_waypoints(fault, tmp_path):
    """Through the relay, every episode's final maps are the clean run's and the mission ends
    0: duplicates are idempotent, the order of arrival does not matter, and a lost reading is
    re-sent by its drone (at-least-once). The quick set runs the three faults in one mission,
    SMOG_FAULTS=full each in its own."""
    ref = reference('plan', 4)
    launch = relayed_launch_file(tmp_path / 'relayed.launch.yaml')
    relay = Relay(fault, N)
    rec = Recorder(N)
    t0 = time.monotonic()
    mission = RelayedMission(launch, **mission_args('plan', 3))
    try:
        rec.wait_for(lambda r: r.states(0), 60, f'the first state:\n{mission.tail(30)}')
        pids = mission.children()
        rc = mission.wait(120)
        del pids
    finally:
        mission.kill()
        relay.close()
        rec.close()
    wall = time.monotonic() - t0
    equal = [e for e in range(3) if _same(_final_maps(rec, e), _ref_maps(ref, e))]
    maes = []
    for e in range(3):
        got = _final_maps(rec, e)
        maes.append(math.nan if got is None else float(np.mean(np.abs(
            got[0] - map_values(ref.episodes[e].final.analysis)))))
    ok = rc == 0 and equal == [0, 1, 2]
    _fault_row(f'relay_{fault.replace("+", "_")}', ok, rc=rc, finish_s=f'{wall:.1f}',
               mae_vs_clean=' '.join(f'{m:.3g}' for m in maes),
               reasons=f'episodes equal: {equal}; relayed {relay.sent}, dropped {relay.dropped}')
    assert rc == 0, mission.tail(40)
    assert 'Traceback' not in mission.output, mission.output[-3000:]
    assert equal == [0, 1, 2], f'final maps equal to the clean run only in episodes {equal}'


class RelayedMission(Mission):
    """The mission run from another launch file (Mission's children() included)."""

    def __init__(self, launch_file, **arguments):
        MissionRunner.__init__(self, {'viewers': 1, **arguments}, launch_file=launch_file)
