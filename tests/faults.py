"""Fault injection for the mission over ROS 2 (issue 12, reliability and security).

A *case* is one bad or forged message (or a few) published on one protocol topic, with the
protocol's QoS, at a chosen moment of a running mission. The table ``CASES`` is data: name,
topic, when to send, a message factory, the refusal counter expected on /diagnostics, and in
which *modes* the case runs, by who forges it:

  stranger   a node of its own, ``/forger``, with no key: the message is unsigned;
  impostor   a node under the authorized node's name (``/assimilator`` for /smog/*,
             ``/drone_<i>/drone`` for observation and status, ``/drone_<i>/policy`` for
             waypoints) that signs as that identity with a key of its own making;
  other_key  a node signing with the real key of another identity of the mission (OTHER),
             one the trust file does not allow on the topic;
  insider    the authorized identity's own key (a faulty node, or its key stolen): identity
             proves nothing wrong, the content alone must be refused (the case's own kinds).

The first three must be refused as ``unauthenticated`` before their content is read. A case
whose message is a *content-valid* forgery (an exact land order, a plausible map) can only be
told by identity: it runs in the first three modes only.

Measured outcome of each (case, mode), against a clean run of the same mission (same seed),
episode by episode (every episode's start cells, readings and actions depend only on the seed):

  refused    the expected counter of the expected node rose in the case's window (from the
             last /diagnostics before the injection to the last before the next injection);
  up         every node process of the mission is the one that started (no death, no respawn);
  finished   the case's episode reached its done state (no stall), and the mission exited 0;
  maps       the episode's final analysis and variance np.array_equal the clean run's (and in
             mode train the learners' per-slot status equals the clean run's);
plus the figures of the results table: real observations sent vs accepted by the assimilator
in the window, forged messages sent, MAE of the final analysis vs the clean run, wall time of
the episode vs the clean one.

Several cases share one mission, one case per episode (episode 0 is a clean warm-up, the last a
clean sentinel), so outcomes stay attributable; a case that stalls, kills or respawns a node or
changes a map ends that mission, and the remaining cases go on in a fresh one (a corrupted node
would otherwise taint the cases after it).
"""
from __future__ import annotations

import array
import copy
import csv
import math
import os
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Optional

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Point
from mission_harness import Mission, Observer, mission_topics
from nacl.signing import SigningKey
from rclpy.duration import Duration

from smog_common import keystore, qos
from smog_common.auth import Signer
from smog_common.convert import map_values
from smog_common.grid import Grid
from smog_msgs.msg import (
    Auth,
    DroneStatus,
    EpisodeStart,
    GlobalState,
    LearnerStatus,
    Observation,
    PollutionMap,
    RewardSplit,
    Waypoint,
)

N = 2                 # drones of the table's missions
BUDGET = 400.0        # m per drone: 4-7 slots per episode
TIME_SCALE = 0.02     # a 50 m move + hover is 0.3 s: a forged reading beats the real one
SEED = 1
SILENCE_S = 3.0
# No new global state for this long is a stall: a clean slot takes well under 1 s, a lost
# drone is marked after SILENCE_S. Deadlines count from progress, not from the start of a
# wait, so a loaded machine is slower, never failed.
PATIENCE_S = 2 * SILENCE_S + 15.0
GRID = Grid(10, 10, 50.0)   # the default scenario's
CELLS = GRID.n

MISSIONS = {
    # the default policy: subscribes the global state and the background
    'plan': dict(mode='greedy_variance_per_m'),
    # online training: the policies also subscribe /smog/rewards and /smog/episode_start
    'train': dict(mode='train', eval_every=0),
}

ASSIMILATOR, DRONE0, POLICY0 = 'assimilator', 'drone drone_0', 'policy drone_0'
# An insider's forgery is refused for its content, or, whatever its content, as a conflict
# (after the genuine message of its key: logged as an alarm) or as replayed (signed before a
# newer genuine message the node has taken): which one depends on the order of arrival.
INSIDER_TOO = ('conflict', 'replayed')


def refusals_expected(case, mode: str) -> tuple:
    """The refusal kinds that count for a case in a mode: a forger's message proves nothing
    (unauthenticated), unless it is refused unread for its size, before its proof is read."""
    if mode in FORGERS:
        return ('unauthenticated',) + tuple(k for k in case.expect[1] if k == 'oversize')
    return case.expect[1] + INSIDER_TOO


_KEYS = []


def mission_keys() -> str:
    """The keystore of the table's missions (one for the test session: the clean runs and the
    cases are one mission's, so its messages can be forged by its own identities)."""
    if not _KEYS:
        root = os.path.join(tempfile.mkdtemp(prefix='smog_faults_'), 'keystore')
        keystore.create(root, N)
        _KEYS.append(root)
    return _KEYS[0]


def mission_args(config: str, episodes: int, **over) -> dict:
    return {**dict(n_drones=N, budget=BUDGET, time_scale=TIME_SCALE, seed=SEED,
                   silence_s=SILENCE_S, episodes=episodes, keystore=mission_keys(),
                   **MISSIONS[config]), **over}


# ---------------------------------------------------------------------------- recording
class Recorder(Observer):
    """The mission harness's observer, plus arrival times, /diagnostics, the background and
    (mode train) the learners' status."""

    def __init__(self, n_drones: int, learners: bool = False):
        self.times = {}
        topics = mission_topics(n_drones) + [
            ('/diagnostics', DiagnosticArray, qos.OBSERVER_VOLATILE),
            ('/smog/background', PollutionMap, qos.OBSERVER)]
        if learners:
            topics += [(f'/drone_{i}/learner', LearnerStatus, qos.OBSERVER_VOLATILE)
                       for i in range(n_drones)]
        super().__init__(n_drones, topics, name='faults_recorder')

    def _add(self, topic, msg):
        with self.lock:
            self.log[topic].append(msg)
            self.times.setdefault(topic, []).append(time.monotonic())

    def timed(self, topic):
        with self.lock:
            return list(zip(self.times.get(topic, []), self.log[topic]))

    def counters(self, at: float) -> dict:
        """node name -> its counters in the last /diagnostics received before `at`."""
        out = {}
        for t, arr in self.timed('/diagnostics'):
            if t >= at:
                break
            for s in arr.status:
                values = {}
                for kv in s.values:
                    try:
                        values[kv.key] = int(kv.value)
                    except ValueError:
                        pass
                out[s.name] = values
        return out

    def states(self, episode=None):
        return [s for s in self.get('/smog/global_state')
                if episode is None or s.episode == episode]


# ---------------------------------------------------------------------------- reference
@dataclass
class EpisodeRef:
    """What a clean run did in one episode."""

    episode: int
    start: Optional[EpisodeStart] = None
    states: list = field(default_factory=list)
    obs: dict = field(default_factory=dict)        # (drone index, step) -> Observation
    waypoints: dict = field(default_factory=dict)  # (drone index, step) -> Waypoint
    rewards: dict = field(default_factory=dict)    # step -> RewardSplit
    learner: dict = field(default_factory=dict)    # (drone index, step) -> (env, train, loss)
    t_start: float = math.nan
    t_done: float = math.nan

    @property
    def final(self) -> Optional[GlobalState]:
        return self.states[-1] if self.states and self.states[-1].done else None

    @property
    def duration_s(self) -> float:
        return self.t_done - self.t_start


def episode_refs(rec: Recorder, n: int) -> dict:
    refs = {}

    def ref(e):
        return refs.setdefault(e, EpisodeRef(e))
    for m in rec.get('/smog/episode_start'):
        r = ref(m.episode)
        if r.start is None:
            r.start = m
    for t, s in rec.timed('/smog/global_state'):
        r = ref(s.episode)
        if not r.states or s.step > r.states[-1].step:
            r.states.append(s)
            if s.done:
                r.t_done = t
            if math.isnan(r.t_start):
                r.t_start = t
    for m in rec.get('/smog/rewards'):
        ref(m.episode).rewards.setdefault(m.step, m)
    for i in range(n):
        for m in rec.get(f'/drone_{i}/observation'):
            ref(m.episode).obs.setdefault((i, m.step), m)
        for m in rec.get(f'/drone_{i}/waypoint'):
            ref(m.episode).waypoints.setdefault((i, m.step), m)
        for m in rec.get(f'/drone_{i}/learner'):
            ref(m.episode).learner.setdefault((i, m.step), (m.env_step, m.train_step,
                                                            _nan_safe(m.loss)))
    return refs


def _nan_safe(x):
    return 'nan' if isinstance(x, float) and math.isnan(x) else x


@dataclass
class Reference:
    """A clean run: its episodes, its background map and its counters at the end."""

    config: str
    episodes: dict
    background: Optional[PollutionMap]
    rc: int
    wall_s: float
    counters: dict
    lines: list = field(default_factory=list)


def clean_run(config: str, episodes: int, timeout: float = 0.0) -> Reference:
    rec = Recorder(N, learners=config == 'train')
    t0 = time.monotonic()
    mission = Mission(**mission_args(config, episodes))
    try:
        rc = mission.wait(timeout or 60 + 8 * episodes)
        time.sleep(0.3)
    finally:
        mission.kill()
        rec.close()
    if rc != 0:
        raise AssertionError(f'the clean {config} run failed ({rc}):\n{mission.tail(40)}')
    bg = rec.get('/smog/background')
    return Reference(config, episode_refs(rec, N), bg[-1] if bg else None, rc,
                     time.monotonic() - t0, rec.counters(math.inf), list(mission.lines))


# ---------------------------------------------------------------------------- the cases
@dataclass
class Ctx:
    """What a factory may use: the trigger, the clean run's episode (and its neighbours)."""

    episode: int
    step: int                          # the trigger's step t
    state: Optional[GlobalState]       # the trigger state (e, t) of this run, when seen
    ref: EpisodeRef
    prev: Optional[EpisodeRef]
    next: Optional[EpisodeRef]
    background: Optional[PollutionMap]

    def obs(self, step, i=0) -> Observation:
        """A copy of drone i's real reading of `step` (the clean run's: this run's twin)."""
        return copy.deepcopy(self.ref.obs[(i, step)])

    def gstate(self) -> GlobalState:
        return copy.deepcopy(self.ref.states[self.step])


@dataclass(frozen=True)
class Case:
    name: str
    topic: str
    make: Callable[[Ctx], object]       # one message or a list of them
    expect: tuple                        # (diagnostics node name, acceptable kinds)
    when: str = 'state'                  # 'state': on GlobalState (e, t); 'obs0': on drone_0's
    #                                       observation (e, t), before the slot closes
    step: int = 1
    modes: tuple = ('stranger', 'impostor', 'other_key', 'insider')
    mission: str = 'plan'
    quick: tuple = ()                    # the modes in which the case is in the quick subset
    note: str = ''


def _set(msg, **fields):
    for k, v in fields.items():
        setattr(msg, k, v)
    return msg


def _obs(**fields):
    return lambda c: _set(c.obs(c.step + 1), **fields)


def _gs(**fields):
    """The trigger state, forged as state t + 1 with these fields changed."""
    return lambda c: _set(c.gstate(), step=c.step + 1, **fields)


def _map_like(m: PollutionMap, values=None, **fields) -> PollutionMap:
    out = copy.deepcopy(m)
    if values is not None:
        out.data = np.asarray(values, dtype=np.float32).tolist()
    return _set(out, **fields)


def _with_map(which, fn):
    def make(c):
        s = _set(c.gstate(), step=c.step + 1)
        m = getattr(s, which)
        setattr(s, which, _map_like(m, fn(map_values(m))))
        return s
    return make


def _waypoint(c, **fields):
    return _set(Waypoint(drone_id='drone_0', episode=c.episode, step=c.step + 1,
                         cell=int(c.ref.waypoints[(0, c.step + 1)].cell)), **fields)


def _start(c, **fields):
    m = copy.deepcopy(c.next.start)
    return _set(m, **fields)


def _reward(c, **fields):
    return _set(copy.deepcopy(c.ref.rewards[c.step + 1]), **fields)


def _other_cell(cell):
    return (int(cell) + 55) % CELLS


def _landed_moved(c):
    # A landing never moves the drone: landed at another cell is a lie.
    return _set(c.obs(c.step + 1), landed=True, ppm=math.nan)


def _landed_with_reading(c):
    here = c.obs(c.step)
    return _set(c.obs(c.step + 1), landed=True, cell=here.cell, position=here.position,
                budget_remaining=here.budget_remaining, ppm=12.5)


def _landed_exact(c):
    here = c.obs(c.step)
    return _set(c.obs(c.step + 1), landed=True, cell=here.cell, position=here.position,
                budget_remaining=here.budget_remaining, ppm=math.nan)


def _same_cell(c):
    here = c.obs(c.step)
    return _set(c.obs(c.step + 1), cell=here.cell, position=here.position,
                budget_remaining=here.budget_remaining - 1.0, ppm=3.0)


def _free_move(c):
    # It moved far and paid nothing for it. (A free move to a neighbour is within the cell's
    # slack a real vehicle has, sensing anywhere in its cell: content cannot tell that one.)
    here = c.obs(c.step)
    far = _other_cell(here.cell)
    x, y = GRID.centre(far)
    return _set(c.obs(c.step + 1), cell=far, position=Point(x=float(x), y=float(y),
                                                            z=here.position.z),
                budget_remaining=here.budget_remaining)


def _off_cell(c):
    o = c.obs(c.step + 1)
    o.position.x += 1000.0
    return o


def _stale_obs(c):
    return _set(c.obs(c.step), ppm=c.obs(c.step).ppm + 1.0)


def _stale_episode_obs(c):
    o = copy.deepcopy(c.prev.obs[(0, 1)])
    o.ppm += 1.0
    return o


def _status(c, **fields):
    o = c.obs(c.step)
    m = DroneStatus(drone_id='drone_0', link_state=DroneStatus.LINK_OK, flight_mode='SIM',
                    armed=True, battery_voltage=math.nan, battery_remaining=0.5,
                    position=o.position)
    m.header.frame_id = 'map'
    return _set(m, **fields)


def _big_map(c):
    s = _set(c.gstate(), step=c.step + 1)
    s.analysis = PollutionMap(width=10000, height=1000, resolution=50.0,
                              quantity='concentration', unit='ppm')
    s.analysis.data = array.array('f', bytes(4 * 10 ** 7))
    return s


def _next_state_episode(c):
    return _set(c.gstate(), episode=c.episode + 1, step=0)


def _stale_state(c):
    s = copy.deepcopy(c.ref.states[c.step - 1])
    s.analysis = _map_like(s.analysis, map_values(s.analysis) + 1.0)
    return s


def _bg(fn, **fields):
    return lambda c: _map_like(c.background, fn(map_values(c.background)), **fields)


def _bg_other_grid(c):
    return _map_like(c.background, np.full(400, 5.0), width=20, height=20, resolution=25.0)


FORGERS = ('stranger', 'impostor', 'other_key')   # refused by identity
Q2 = FORGERS + ('insider',)
OBS0, WP0, ST0 = '/drone_0/observation', '/drone_0/waypoint', '/drone_0/status'
GS, BG, ES, RW = '/smog/global_state', '/smog/background', '/smog/episode_start', '/smog/rewards'
# A content refusal: malformed ('invalid') or impossible for the mission ('implausible').
INV = ('invalid', 'implausible')

CASES = [
    # --- observations (the assimilator), the awaited reading of step t + 1 forged -----
    Case('obs_nan_ppm', OBS0, _obs(ppm=math.nan), (ASSIMILATOR, INV), quick=Q2),
    Case('obs_inf_ppm', OBS0, _obs(ppm=math.inf), (ASSIMILATOR, INV)),
    Case('obs_negative_ppm', OBS0, _obs(ppm=-7.0), (ASSIMILATOR, INV)),
    Case('obs_5e5_ppm', OBS0, _obs(ppm=5e5), (ASSIMILATOR, INV)),
    Case('obs_offgrid_cell', OBS0, _obs(cell=100000), (ASSIMILATOR, INV)),
    Case('obs_budget_grew', OBS0, _obs(budget_remaining=BUDGET + 100.0), (ASSIMILATOR, INV)),
    Case('obs_nan_budget', OBS0, _obs(budget_remaining=math.nan), (ASSIMILATOR, INV)),
    Case('obs_free_move', OBS0, _free_move, (ASSIMILATOR, INV),
         note='another cell, budget unchanged'),
    Case('obs_position_off_cell', OBS0, _off_cell, (ASSIMILATOR, INV),
         note='position 1 km from the cell it names'),
    Case('obs_same_cell', OBS0, _same_cell, (ASSIMILATOR, INV)),
    Case('obs_wrong_drone_id', OBS0, lambda c: c.obs(c.step + 1, i=1), (ASSIMILATOR, INV),
         note="drone_1's reading on /drone_0/observation"),
    Case('obs_future_step', OBS0, lambda c: _set(c.obs(c.step + 1), step=c.step + 5),
         (ASSIMILATOR, ('future',))),
    Case('obs_future_episode', OBS0, lambda c: _set(c.obs(0), episode=c.episode + 1),
         (ASSIMILATOR, ('future',))),
    Case('obs_stale_step', OBS0, _stale_obs, (ASSIMILATOR, ('stale',))),
    Case('obs_stale_episode', OBS0, _stale_episode_obs, (ASSIMILATOR, ('stale',))),
    Case('obs_landed_moved', OBS0, _landed_moved, (ASSIMILATOR, INV), quick=('insider',),
         note='forged landed=true at another cell'),
    Case('obs_landed_with_reading', OBS0, _landed_with_reading, (ASSIMILATOR, INV),
         note='forged landed=true with a finite reading'),
    Case('obs_landed_exact', OBS0, _landed_exact, (ASSIMILATOR, INV), modes=FORGERS,
         note='a content-valid landing: only identity tells'),
    # --- heartbeats (the assimilator) ----------------------------------------------------
    Case('status_wrong_drone_id', ST0, lambda c: _status(c, drone_id='drone_1'),
         (ASSIMILATOR, INV), quick=FORGERS,
         note="a heartbeat for drone_1 on drone_0's topic"),
    Case('status_bad_link_state', ST0, lambda c: _status(c, link_state=77), (ASSIMILATOR, INV)),
    Case('status_offgrid_position', ST0,
         lambda c: _status(c, position=Point(x=1e9, y=-1e9, z=2.0)), (ASSIMILATOR, INV)),
    # --- waypoints (drone_0), forged before the policy's own for step t + 1 --------------
    Case('wp_offgrid', WP0, lambda c: _waypoint(c, cell=100000), (DRONE0, INV), when='obs0',
         quick=('insider',)),
    Case('wp_same_cell', WP0, lambda c: _waypoint(c, cell=int(c.obs(c.step).cell)),
         (DRONE0, INV), when='obs0', modes=FORGERS,
         note="staying put is the env's illegal action, a landing: only identity tells"),
    Case('wp_future_step', WP0, lambda c: _waypoint(c, step=c.step + 5), (DRONE0, ('future',)),
         when='obs0'),
    Case('wp_future_episode', WP0, lambda c: _waypoint(c, episode=c.episode + 1, step=1),
         (DRONE0, ('future',)), when='obs0'),
    Case('wp_stale_step', WP0,
         lambda c: _waypoint(c, step=c.step, cell=_other_cell(c.obs(c.step).cell)),
         (DRONE0, ('stale', 'duplicate')), when='obs0'),
    Case('wp_wrong_drone_id', WP0, lambda c: _waypoint(c, drone_id='drone_1'), (DRONE0, INV),
         when='obs0'),
    Case('wp_land', WP0, lambda c: _waypoint(c, land=True, cell=0), (DRONE0, INV),
         when='obs0', modes=FORGERS, quick=FORGERS,
         note='a content-valid land order: only identity tells'),
    # --- global states (policy drone_0), forged as state t + 1 before the real one -------
    Case('gs_done_active', GS, _gs(done=True), (POLICY0, INV), quick=('insider',),
         note='done while drones are active'),
    Case('gs_step_plus_one', GS, _gs(), (POLICY0, ('invalid', 'future')), modes=FORGERS,
         note='state t again as t + 1: drones skipped at the slot deadline stay where they '
              'were, so only identity tells'),
    Case('gs_next_episode', GS, _next_state_episode, (POLICY0, ('invalid', 'future')),
         note='episode e + 1 step 0 while e runs'),
    Case('gs_nan_map', GS, _with_map('analysis', lambda v: np.full_like(v, np.nan)),
         (POLICY0, INV), quick=FORGERS),
    Case('gs_negative_variance', GS, _with_map('variance', lambda v: -1.0 - v), (POLICY0, INV)),
    Case('gs_stale', GS, _stale_state, (POLICY0, ('stale', 'duplicate'))),
    Case('gs_wrong_sizes', GS, _gs(positions=[Point(x=25.0, y=25.0, z=2.0)], budgets=[1.0]),
         (POLICY0, INV)),
    Case('gs_ragged_map', GS, _with_map('analysis', lambda v: v[:50]), (POLICY0, INV)),
    Case('gs_claims_1e7_cells', GS,
         lambda c: _set(_gs()(c), analysis=PollutionMap(width=10000, height=1000,
                                                        resolution=50.0)), (POLICY0, INV)),
    Case('gs_1e7_cells', GS, _big_map, (POLICY0, ('oversize',) + INV), note='a 40 MB map'),
    Case('gs_budget_grew', GS, lambda c: _set(_gs()(c), budgets=[b + 1000.0 for b in
                                                                c.gstate().budgets]),
         (POLICY0, INV)),
    Case('gs_unknown_drones', GS, _gs(drone_ids=['drone_7', 'drone_8']), (POLICY0, INV)),
    # --- the background (policy drone_0) ---------------------------------------------------
    Case('bg_wrong_size', BG, _bg(lambda v: v[:50]), (POLICY0, INV)),
    Case('bg_nan', BG, _bg(lambda v: np.full_like(v, np.nan)), (POLICY0, INV)),
    Case('bg_negative', BG, _bg(lambda v: -v - 1.0), (POLICY0, INV)),
    Case('bg_other_grid', BG, _bg_other_grid, (POLICY0, INV)),
    Case('bg_plausible', BG, _bg(lambda v: 1.5 * v), (POLICY0, INV), modes=FORGERS,
         quick=('impostor',),
         note='a content-valid background: only identity tells'),
    # --- episode starts (drone_0) ------------------------------------------------------------
    Case('es_mid_episode', ES, lambda c: _start(c), (DRONE0, ('invalid', 'future')),
         modes=FORGERS, quick=('other_key',),
         note="the clean run's next EpisodeStart, while this episode runs: a drone the "
              'assimilator gave up on takes the next start mid-flight, so only identity tells'),
    Case('es_bad_cell', ES, lambda c: _start(c, start_cells=[1, 999]), (DRONE0, INV)),
    Case('es_negative_budget', ES, lambda c: _start(c, budgets=[-5.0, BUDGET]), (DRONE0, INV)),
    Case('es_nan_budget', ES, lambda c: _start(c, budgets=[math.nan, math.nan]), (DRONE0, INV)),
    Case('es_length_mismatch', ES, lambda c: _start(c, start_cells=[3]), (DRONE0, INV)),
    Case('es_same_cells', ES, lambda c: _start(c, start_cells=[7, 7]), (DRONE0, INV)),
    Case('es_stale', ES, lambda c: copy.deepcopy(c.prev.start), (DRONE0, ('stale', 'duplicate'))),
    # --- reward splits (mode train: policy drone_0), forged for step t + 1 ------------------
    Case('rw_length_mismatch', RW, lambda c: _reward(c, rewards=[0.5]), (POLICY0, INV),
         mission='train', quick=Q2),
    Case('rw_nan', RW, lambda c: _reward(c, rewards=[math.nan] * N), (POLICY0, INV),
         mission='train'),
    Case('rw_wrong_scheme', RW, lambda c: _reward(c, scheme='equal_split'), (POLICY0, INV),
         mission='train'),
    Case('rw_unknown_drones', RW, lambda c: _reward(c, drone_ids=['drone_7', 'drone_8']),
         (POLICY0, INV), mission='train'),
    Case('rw_future', RW, lambda c: _reward(c, step=c.step + 5), (POLICY0, ('future',)),
         mission='train'),
]
BY_NAME = {c.name: c for c in CASES}


def runs(full: bool) -> list:
    """(case, mode) pairs: the whole table, or its quick subset."""
    return [(c, m) for c in CASES for m in c.modes if full or m in c.quick]


# ---------------------------------------------------------------------------- the forger
def authorized(topic: str) -> tuple:
    """(name, namespace) of the node allowed to publish on a protocol topic."""
    if topic.startswith('/smog/'):
        return 'assimilator', '/'
    ns, leaf = topic.rsplit('/', 1)
    return ('policy' if leaf == 'waypoint' else 'drone'), ns


def profile(topic: str):
    if topic.endswith('/status'):
        return qos.STATUS
    if topic in (GS, RW) or topic.endswith(('/observation', '/waypoint')):
        return qos.EVENTS
    return qos.LATEST


def other_identity(topic: str) -> str:
    """An identity of the mission the trust file does not allow on `topic`."""
    return '/drone_1/policy' if not topic.endswith('/waypoint') else '/drone_1/drone'


class Forger:
    """Publishes forged messages from nodes of this process, signed as its mode says (see the
    module's docstring) with the mission keystore `keys`. No executor: publishers need none."""

    def __init__(self, keys: str):
        if not rclpy.ok():
            rclpy.init()
        self.keys, self.trust = keys, keystore.load_trust(keys)
        self.nodes = {}
        self.sent = []        # every message published, to tell them apart in the record
        self.pub = self.signer = None

    def node(self, name, ns):
        if (name, ns) not in self.nodes:
            self.nodes[(name, ns)] = rclpy.create_node(name, namespace=ns)
        return self.nodes[(name, ns)]

    def open(self, mode: str, topic: str, msg_type, match_s: float = 3.0):
        """A publisher on `topic`, once every subscriber in the graph has matched it."""
        self.close()
        name, ns = authorized(topic)
        identity = f"{ns.rstrip('/')}/{name}"
        under_name = mode in ('impostor', 'insider')
        node = self.node(name, ns) if under_name else self.node('forger', '/')
        if mode == 'impostor':
            self.signer = Signer(identity, self.trust.mission, SigningKey.generate())
        elif mode in ('other_key', 'insider'):
            who = identity if mode == 'insider' else other_identity(topic)
            self.signer = Signer(who, self.trust.mission,
                                 keystore.load_private_key(self.keys, who, self.trust))
        self.pub = (node, node.create_publisher(msg_type, topic, profile(topic)))
        deadline = time.monotonic() + match_s
        while time.monotonic() < deadline:
            if self.pub[1].get_subscription_count() >= max(1, node.count_subscribers(topic)):
                break
            time.sleep(0.005)

    def send(self, topic: str, msgs):
        for m in msgs:
            m.auth = Auth()   # a copy of a clean run's message: its own proof goes
            if self.signer is not None:
                self.signer.sign(topic, m)
            self.pub[1].publish(m)
            self.sent.append(m)
        self.pub[1].wait_for_all_acked(Duration(seconds=2))

    def close(self):
        if self.pub is not None:
            node, pub = self.pub
            node.destroy_publisher(pub)  # transient local: left alive it would replay them
            self.pub = self.signer = None

    def destroy(self):
        self.close()
        for node in self.nodes.values():
            node.destroy_node()
        self.nodes = {}


# ---------------------------------------------------------------------------- outcomes
@dataclass
class Outcome:
    case: str
    mode: str
    topic: str
    expected: str
    episode: int = -1
    mission_no: int = -1
    injected: bool = False
    refused: bool = False
    up: bool = True
    finished: bool = False
    maps_equal: bool = False
    learners_equal: Optional[bool] = None
    rc: Optional[int] = None
    deltas: dict = field(default_factory=dict)   # counters of the expected node that moved
    obs_sent: int = 0
    obs_forged: int = 0
    obs_accepted: Optional[int] = None
    mae: float = math.nan
    wall_s: float = math.nan
    clean_wall_s: float = math.nan
    reasons: list = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return (self.injected and self.refused and self.up and self.finished
                and self.maps_equal and self.learners_equal is not False and self.rc in (None, 0)
                and not self.reasons)

    def fail(self, why: str):
        self.reasons.append(why)

    def row(self) -> dict:
        return dict(case=self.case, mode=self.mode, topic=self.topic, expected=self.expected,
                    outcome='pass' if self.passed else 'FAIL', episode=self.episode,
                    refused=self.refused, up=self.up, finished=self.finished,
                    maps_equal=self.maps_equal, rc=self.rc,
                    counters=' '.join(f'{k}+{v}' for k, v in sorted(self.deltas.items())),
                    obs_sent=self.obs_sent, obs_accepted=self.obs_accepted,
                    obs_forged=self.obs_forged, mae_vs_clean=f'{self.mae:.4g}',
                    finish_s=f'{self.wall_s:.2f}', clean_finish_s=f'{self.clean_wall_s:.2f}',
                    reasons='; '.join(self.reasons))


def _ok_for(case: Case, ref: EpisodeRef, refs: dict) -> bool:
    """Can the case be played in this clean episode (enough slots, drone_0 still flying)?"""
    t = case.step
    if ref.final is None or len(ref.states) < t + 3 or ref.episode < 1:
        return False
    for s in (t, t + 1):
        o = ref.obs.get((0, s))
        if o is None or o.landed or (1, s) not in ref.obs or ref.obs[(1, s)].landed:
            return False
    if (0, t + 1) not in ref.waypoints or (t + 1) not in ref.rewards and case.mission == 'train':
        return False
    return refs.get(ref.episode + 1) is not None and refs[ref.episode + 1].start is not None


def plan_episodes(pairs, reference: Reference, first: int = 1) -> list:
    """(case, mode, episode): each pair in the next clean episode it can be played in; the
    pairs that found none are left out."""
    out, e = [], first
    episodes = reference.episodes
    for case, mode in pairs:
        while e in episodes and not _ok_for(case, episodes[e], episodes):
            e += 1
        if e not in episodes or e + 1 not in episodes:
            break
        out.append((case, mode, e))
        e += 1
    return out


def episodes_needed(n_pairs: int) -> int:
    """Clean episodes for n cases: warm-up, the cases, a sentinel, and slack for episodes too
    short to play a case in)."""
    return 2 + n_pairs + max(4, n_pairs // 3)


def _alive(pid):
    try:
        os.kill(pid, 0)
        return True
    except ProcessLookupError:
        return False


def _equal(a: GlobalState, b: GlobalState) -> bool:
    return (np.array_equal(map_values(a.analysis), map_values(b.analysis))
            and np.array_equal(map_values(a.variance), map_values(b.variance)))


def run_cases(pairs, reference: Reference, log=print) -> list:
    """Play (case, mode) pairs against the reference's missions; one Outcome each, in order."""
    results = {}
    todo = list(pairs)
    mission_no = 0
    while todo:
        mission_no += 1
        plan = plan_episodes(todo, reference)
        if not plan:
            for c, m in todo:
                o = Outcome(c.name, m, c.topic, str(c.expect))
                o.fail(f'no clean episode left to play it in (the clean run has '
                       f'{len(reference.episodes)}): raise episodes_needed')
                results[(c.name, m)] = o
            break
        done = _run_mission(plan, reference, mission_no, log)
        for o in done:
            results[(o.case, o.mode)] = o
        todo = [(c, m) for c, m in todo if (c.name, m) not in results]
    return [results[(c.name, m)] for c, m in pairs]


def _run_mission(plan, reference: Reference, mission_no: int, log) -> list:
    """One mission, playing the planned cases until one taints it; their Outcomes."""
    refs, config = reference.episodes, reference.config
    last = plan[-1][2]
    episodes = last + 2            # a clean sentinel after the last case
    rec = Recorder(N, learners=config == 'train')
    forger = Forger(mission_keys())
    mission = Mission(**mission_args(config, episodes))
    outcomes, windows = [], []     # windows: (outcome, t_inject, line index)
    pids = []
    aborted = False

    def moving():   # the mission's progress: the distinct global states seen
        return len(rec.get(GS))
    try:
        try:
            rec.wait_for(lambda r: any(s.step >= 1 for s in r.states(0)), 120,
                         f'the warm-up episode of mission {mission_no}')
        except AssertionError as exc:   # no mission to play in: every planned case fails
            for case, mode, e in plan:
                o = Outcome(case.name, mode, case.topic, str(case.expect), episode=e,
                            mission_no=mission_no)
                o.fail(f'{exc}; output: {mission.tail(8)}')
                outcomes.append(o)
            aborted = True
            raise
        pids = mission.children()
        for case, mode, e in plan:
            ref = refs[e]
            o = Outcome(case.name, mode, case.topic,
                        f'{case.expect[0]}: ' + '|'.join(refusals_expected(case, mode)),
                        episode=e, mission_no=mission_no, clean_wall_s=ref.duration_s)
            outcomes.append(o)
            if mission.poll() is not None:
                o.fail(f'the mission had ended (rc {mission.poll()}) before episode {e}')
                aborted = True
                break
            # Arm: the episode has begun; the forger matches its subscribers now.
            try:
                rec.wait_for(lambda r, e=e: any(s.episode >= e for s in r.states()),
                             PATIENCE_S, f'episode {e}', moving)
            except AssertionError as exc:
                o.fail(f'stalled before the case: {exc}')
                aborted = True
                break
            forger.open(mode, case.topic, _type_of(case.topic))
            trigger = _trigger(rec, case, e)
            try:
                rec.wait_for(lambda r, trigger=trigger: trigger() is not None, PATIENCE_S,
                             f'the trigger of {case.name} (episode {e} step {case.step})',
                             moving)
            except AssertionError as exc:
                o.fail(f'never triggered: {exc}')
                aborted = True
                break
            state = next((s for s in rec.states(e) if s.step == case.step), None)
            ctx = Ctx(e, case.step, state, ref, refs.get(e - 1), refs.get(e + 1),
                      reference.background)
            msgs = case.make(ctx)
            msgs = msgs if isinstance(msgs, list) else [msgs]
            t_inject = time.monotonic()
            windows.append((o, t_inject, len(mission.lines)))
            forger.send(case.topic, msgs)
            o.injected, o.obs_forged = True, len(msgs) if case.topic.endswith('observation') else 0
            # The case's episode must finish, as in the clean run.
            # The assimilator's word, not the wire's: a forged done state is on the wire too,
            # and an insider's is signed as the genuine one is: only what we did not send
            # counts (the log line can come before the final state reaches the recorder).
            def own(e=e):
                return [s for s in rec.states(e) if not any(s == f for f in forger.sent)]
            try:
                rec.wait_for(lambda r, e=e: any(f']: episode {e} done' in line
                                                for line in list(mission.lines)),
                             PATIENCE_S, f'the end of episode {e}', moving)
                rec.wait_for(lambda r: any(s.done for s in own()), PATIENCE_S,
                             f'the final state of episode {e}', moving)
                o.finished = True
            except AssertionError:
                o.fail(f'episode {e} did not finish (stalled at step '
                       f'{max([s.step for s in own()], default=-1)})')
            final = max((s for s in own() if s.done), key=lambda s: s.step, default=None)
            times = [t for t, s in rec.timed(GS)
                     if s.episode == e and not any(s == f for f in forger.sent)]
            if final is not None:
                o.maps_equal = _equal(final, ref.final)
                o.mae = float(np.mean(np.abs(map_values(final.analysis)
                                             - map_values(ref.final.analysis))))
                o.wall_s = times[-1] - (times[0] if times else math.nan)
                if not o.maps_equal:
                    o.fail(f'final maps differ from the clean run (MAE {o.mae:.4g} ppm)')
            if config == 'train':
                time.sleep(0.5)   # the learners' status of the last slot
                got = episode_refs(rec, N).get(e)
                o.learners_equal = got is not None and got.learner == ref.learner
                if not o.learners_equal:
                    o.fail('the learners\' per-slot status differs from the clean run')
            down = [p for p in pids if not _alive(p)] or sorted(set(pids) - set(mission.children()))
            if down:
                o.up = False
                o.fail(f'node process(es) {down} went down')
            if not o.passed and (not o.up or not o.finished or not o.maps_equal
                                 or o.learners_equal is False):
                time.sleep(1.5)   # the refusal's /diagnostics, before the mission goes
                aborted = True
                break
            forger.close()
        if not aborted:
            # wait()'s timeout counts from the mission's start: give the sentinel its time.
            rc = mission.wait(time.monotonic() - mission.started + 3 * refs[last].duration_s
                              + 30)
        else:
            rc = None
    except Exception as exc:  # noqa: BLE001 -- reported per case
        if outcomes and not outcomes[-1].reasons:
            outcomes[-1].fail(f'harness: {type(exc).__name__}: {exc}')
        rc = None
        aborted = True
    finally:
        t_end = time.monotonic()
        if mission.poll() is None:
            mission.stop(10)
        mission.kill()
        forger.destroy()
        rec_final = rec
        rec.close()
    # Windows: each case from its injection to the next one's (or the end of the mission).
    bounds = [w[1] for w in windows[1:]] + [t_end]
    lines_end = [w[2] for w in windows[1:]] + [len(mission.lines)]
    for (o, t0, line0), t1, line1 in zip(windows, bounds, lines_end):
        case = BY_NAME[o.case]
        node, kinds = case.expect[0], refusals_expected(case, o.mode)
        before, after = rec_final.counters(t0), rec_final.counters(t1)
        b, a = before.get(node, {}), after.get(node, {})
        o.deltas = {k: a.get(k, 0) - b.get(k, 0) for k in set(a) | set(b)
                    if a.get(k, 0) != b.get(k, 0) and k not in ('episode', 'step')}
        o.refused = any(o.deltas.get(k, 0) > 0 for k in kinds)
        if not o.refused:
            o.fail(f'no {"/".join(kinds)} refusal counted by {node!r} '
                   f'(its counters moved: {o.deltas or "none"})')
        aa, ab = after.get(ASSIMILATOR, {}), before.get(ASSIMILATOR, {})
        if 'accepted' in aa:
            o.obs_accepted = aa['accepted'] - ab.get('accepted', 0)
        o.obs_sent = sum(1 for i in range(N)
                         for t, m in rec_final.timed(f'/drone_{i}/observation')
                         if t0 <= t < t1 and not any(m == f for f in forger.sent))
        seg = mission.lines[line0:line1]
        bad = [x for x in seg if 'process has died' in x or 'Traceback' in x]
        if bad:
            o.up = False
            o.fail(f'in the output: {bad[0][:200]}')
        o.rc = None if aborted else rc   # an aborted mission's exit is no one case's
        if o.rc not in (None, 0):
            o.fail(f'mission exit status {o.rc}')
    if aborted and outcomes and not outcomes[-1].reasons:
        outcomes[-1].fail('mission aborted')
    for o in outcomes:
        log(f'[faults] mission {mission_no} episode {o.episode} {o.case} ({o.mode}): '
            f'{"pass" if o.passed else "FAIL: " + "; ".join(o.reasons)}')
    return [o for o in outcomes if o.injected or o.reasons]


def _type_of(topic: str):
    return {GS: GlobalState, BG: PollutionMap, ES: EpisodeStart, RW: RewardSplit}.get(topic) or \
        {'observation': Observation, 'waypoint': Waypoint, 'status': DroneStatus}[
            topic.rsplit('/', 1)[1]]


def _trigger(rec: Recorder, case: Case, e: int):
    if case.when == 'state':
        return lambda: next((s for s in rec.states(e) if s.step >= case.step), None)
    return lambda: next((m for m in rec.get('/drone_0/observation')
                         if m.episode == e and m.step >= case.step), None)


# ---------------------------------------------------------------------------- the table
TABLE_ENV = 'SMOG_FAULTS_TABLE'
OUT_DIR = os.path.join(os.path.dirname(__file__), '..', 'out', 'faults')


def write_table(rows: list, name: str) -> Optional[str]:
    """With SMOG_FAULTS_TABLE=1: rows (dicts) as out/faults/<name>.csv and .md."""
    if not rows or os.environ.get(TABLE_ENV, '') in ('', '0'):
        return None
    os.makedirs(OUT_DIR, exist_ok=True)
    keys = list(rows[0])
    for r in rows[1:]:
        keys += [k for k in r if k not in keys]
    path = os.path.join(OUT_DIR, f'{name}.csv')
    with open(path, 'w', newline='') as f:
        w = csv.DictWriter(f, keys)
        w.writeheader()
        w.writerows(rows)
    with open(os.path.join(OUT_DIR, f'{name}.md'), 'w') as f:
        f.write('| ' + ' | '.join(keys) + ' |\n|' + '---|' * len(keys) + '\n')
        for r in rows:
            f.write('| ' + ' | '.join(str(r.get(k, '')).replace('|', '/') for k in keys)
                    + ' |\n')
    return path


class Rows:
    """Result rows gathered across one test module, written once at its end."""

    def __init__(self):
        self.rows, self.lock = [], threading.Lock()

    def add(self, row: dict):
        with self.lock:
            self.rows.append(row)
