"""The demo's report from a mission recording: the numbers of summary.json (the pictures:
plots.py).

    recording = read_recording('out/demo/mission.mcap')
    check_complete(recording, episodes, scenario_grid)
    summary = summarize(recording, truth, params, mission, facts)
    plots.draw(maps_png, convergence_png, recording, truth, summary)   # the pictures

Pure: the MCAP is decoded by mcap-ros2-support (as Foxglove reads it), not by rclpy, so
nothing here needs a ROS graph. Recorded messages the nodes would refuse for their form (a
drone's message on another drone's topic, a cell outside the map, a reading that is not a
concentration, a map of the wrong size, arrays of unequal length, a slot the episode has no
global state of) are left out and listed in Recording.skipped, never trusted nor fatal.
"""
from __future__ import annotations

import collections
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from smog_common import topics
from smog_common.convert import map_grid, map_values
from smog_common.grid import Grid

__all__ = ['Episode', 'Recording', 'RecordingError', 'check_complete', 'collect',
           'read_recording', 'result_line', 'summarize', 'summarize_episode']


class RecordingError(Exception):
    """The recording lacks what the report is made of."""


@dataclass
class Episode:
    """One episode as recorded: keyed messages, first copy kept (as the nodes keep it)."""

    episode: int
    start: object = None
    states: dict = field(default_factory=dict)        # step -> GlobalState
    rewards: dict = field(default_factory=dict)       # step -> RewardSplit
    observations: dict = field(default_factory=lambda: collections.defaultdict(dict))
    waypoints: dict = field(default_factory=lambda: collections.defaultdict(dict))
    # drone -> [(x, y)] from its status in arrival order: where it really flew (a vehicle's
    # own reports over MAVLink; the simulated drone's interpolated flight).
    paths: dict = field(default_factory=lambda: collections.defaultdict(list))


@dataclass
class Recording:
    background: object                                # the first well-formed PollutionMap
    grid: Grid
    episodes: dict = field(default_factory=dict)      # episode -> Episode
    skipped: list = field(default_factory=list)       # what was left out, and why


# ------------------------------------------------------------------------------ reading

def _kind(topic: str) -> Optional[str]:
    """What a topic carries for the report, None for topics it does not read."""
    if topic in (topics.GLOBAL_STATE, topics.REWARDS, topics.EPISODE_START, topics.BACKGROUND):
        return topic
    name = topic.rsplit('/', 1)[-1]
    if topic.count('/') == 2 and name in (topics.OBSERVATION, topics.WAYPOINT,
                                          topics.DRONE_STATUS):
        return name
    return None


def read_recording(path) -> Recording:
    """The report's messages of an MCAP mission recording, checked (see collect)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    with open(path, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        wanted = None if summary is None else [
            c.topic for c in summary.channels.values() if _kind(c.topic)]
        return collect((channel.topic, msg) for _, channel, _, msg in
                       reader.iter_decoded_messages(topics=wanted, log_time_order=True))


def collect(messages: Iterable[tuple[str, object]]) -> Recording:
    """A Recording of (topic, message) pairs in arrival order; other topics are ignored."""
    messages = [(t, m) for t, m in messages if _kind(t)]
    grid = background = None
    for topic, m in messages:
        if topic == topics.BACKGROUND and _map_grid(m) is not None:
            grid, background = _map_grid(m), m
            break
    if background is None:
        raise RecordingError(f'the recording has no background map ({topics.BACKGROUND})')
    recording = Recording(background, grid)
    current = None  # statuses carry no episode: they belong to the latest episode started
    for topic, m in messages:
        kind = _kind(topic)
        if kind == topics.DRONE_STATUS:
            if current is not None and not _check_drone(m, topic) and _on_map(m, grid):
                current.paths[m.drone_id].append((m.position.x, m.position.y))
            continue
        why = _CHECKS[kind](m, topic, grid)
        if why:
            keys = ', '.join(f'{k} {getattr(m, k)}' for k in ('episode', 'step') if hasattr(m, k))
            recording.skipped.append(f'{topic}{f" ({keys})" if keys else ""}: {why}')
            continue
        if kind == topics.BACKGROUND:    # the first is the map
            continue
        ep = recording.episodes.setdefault(m.episode, Episode(m.episode))
        if kind == topics.GLOBAL_STATE:
            ep.states.setdefault(m.step, m)
        elif kind == topics.REWARDS:
            ep.rewards.setdefault(m.step, m)
        elif kind == topics.EPISODE_START:
            ep.start = ep.start or m
            current = ep
        elif kind == topics.OBSERVATION:
            ep.observations[m.drone_id].setdefault(m.step, m)
        else:
            ep.waypoints[m.drone_id].setdefault(m.step, m)
    _drop_unknown_slots(recording)
    return recording


def _map_grid(m) -> Optional[Grid]:
    try:
        grid = map_grid(m)
    except (TypeError, ValueError):
        return None
    return grid if len(m.data) == grid.n else None


def _on_map(m, grid) -> bool:
    x, y = m.position.x, m.position.y
    x0, x1, y0, y1 = grid.extent
    return _finite(x, y) and x0 <= x <= x1 and y0 <= y <= y1


def _finite(*values) -> bool:
    return all(math.isfinite(v) for v in values)


def _check_background(m, topic, grid) -> Optional[str]:
    return None if _map_grid(m) else 'its data is not width x height values'


def _check_state(m, topic, grid) -> Optional[str]:
    k = len(m.drone_ids)
    if not len(m.positions) == len(m.budgets) == len(m.active) == k:
        return 'drone_ids, positions, budgets and active differ in length'
    for name in ('analysis', 'variance'):
        g = _map_grid(getattr(m, name))
        if g is None or g.shape != grid.shape:
            return f'its {name} is not a {grid.width} x {grid.height} map'
    return None


def _check_rewards(m, topic, grid) -> Optional[str]:
    if m.step < 1:
        return 'rewards belong to slots >= 1'
    if len(m.drone_ids) != len(m.rewards):
        return 'drone_ids and rewards differ in length'
    return None if _finite(m.team_reward, *m.rewards) else 'a reward is not finite'


def _check_start(m, topic, grid) -> Optional[str]:
    if not len(m.drone_ids) == len(m.start_cells) == len(m.budgets):
        return 'drone_ids, start_cells and budgets differ in length'
    if any(c >= grid.n for c in m.start_cells):
        return f'a start cell outside the {grid.n}-cell map'
    return None if _finite(*m.budgets) and min(m.budgets, default=0) >= 0 else 'a bad budget'


def _check_drone(m, topic) -> Optional[str]:
    owner = topic.split('/')[1]
    return None if m.drone_id == owner else f"{m.drone_id!r}'s message on {owner}'s topic"


def _check_observation(m, topic, grid) -> Optional[str]:
    if m.cell >= grid.n:
        return f'cell {m.cell} outside the {grid.n}-cell map'
    if not m.landed and not (_finite(m.ppm) and m.ppm >= 0):
        return f'reading {m.ppm!r} ppm is not a concentration'
    if not (_finite(m.budget_remaining, m.position.x, m.position.y) and m.budget_remaining >= 0):
        return 'a position or budget that is not finite'
    return _check_drone(m, topic)


def _check_waypoint(m, topic, grid) -> Optional[str]:
    if m.step < 1:
        return 'waypoints belong to slots >= 1'
    if not m.land and m.cell >= grid.n:
        return f'cell {m.cell} outside the {grid.n}-cell map'
    return _check_drone(m, topic)


# kind -> check(message, topic, grid): why the report leaves the message out, or None.
_CHECKS = {topics.BACKGROUND: _check_background, topics.GLOBAL_STATE: _check_state,
           topics.REWARDS: _check_rewards, topics.EPISODE_START: _check_start,
           topics.OBSERVATION: _check_observation, topics.WAYPOINT: _check_waypoint}


def _drop_unknown_slots(recording: Recording):
    # A drone's message or a reward of a slot the assimilator never closed is not the mission's.
    for ep in recording.episodes.values():
        keyed = [(f'{d}/{what}', by_step) for what, by_drone in (
            (topics.OBSERVATION, ep.observations), (topics.WAYPOINT, ep.waypoints))
            for d, by_step in by_drone.items()] + [('rewards', ep.rewards)]
        for what, by_step in keyed:
            for t in sorted(set(by_step) - set(ep.states)):
                del by_step[t]
                recording.skipped.append(f'{what} (episode {ep.episode}, step {t}): the '
                                         f'episode has no global state of step {t}')


def check_complete(recording: Recording, expected: int, grid: Grid):
    """Raise RecordingError unless the map is ``grid``'s and every one of ``expected``
    episodes has every slot's state (in order), reward, and each drone's messages."""
    if (recording.grid.width, recording.grid.height) != (grid.width, grid.height):
        raise RecordingError(f'the mission map is {recording.grid.width} x '
                             f'{recording.grid.height}, the scenario is {grid.width} x '
                             f'{grid.height}')
    for e in range(expected):
        if e not in recording.episodes:
            raise RecordingError(f'the recording has no messages of episode {e}')
        _check_episode(recording.episodes[e])


def _check_episode(ep: Episode):
    e, steps = ep.episode, sorted(ep.states)
    last = steps[-1] if steps else -1
    if steps != list(range(last + 1)) or last < 0 or not ep.states[last].done:
        missing = sorted(set(range(last + 1)) - set(steps))
        raise RecordingError(f'episode {e}: the recording misses global states {missing} or '
                             f'the final (done) state (has steps {steps[:3]}..{steps[-3:]})')
    missing = sorted(set(range(1, last + 1)) - set(ep.rewards))
    if missing:
        raise RecordingError(f'episode {e}: the recording misses the rewards of slots {missing}')
    ids = list(ep.states[0].drone_ids)
    if ep.start is None or list(ep.start.drone_ids) != ids:
        raise RecordingError(f'episode {e}: the recording misses its EpisodeStart for {ids}')
    # A drone active after slot t reported slot t (the assimilator waited for it), and
    # a drone active after slot t - 1 was sent a waypoint for slot t.
    for i, d in enumerate(ids):
        no_obs = [t for t in steps if ep.states[t].active[i] and t not in ep.observations[d]]
        no_wp = [t for t in steps[1:] if ep.states[t - 1].active[i]
                 and t not in ep.waypoints[d]]
        if no_obs or no_wp:
            what = ([f'observations of slots {no_obs}'] if no_obs else []) + \
                ([f'waypoints of slots {no_wp}'] if no_wp else [])
            raise RecordingError(f"episode {e}: the recording misses {d}'s "
                                 f"{' and '.join(what)}")


# ------------------------------------------------------------------------------ summary

def _path_length(xy: np.ndarray) -> float:
    return float(np.hypot(*np.diff(xy, axis=0).T).sum()) if len(xy) > 1 else 0.0


def _flights(ep: Episode, final) -> dict:
    # Per drone, from its observations: distance, budget used, cells, moves; and the lost.
    start_budget = dict(zip(ep.start.drone_ids, ep.start.budgets))
    distance, used, cells, moves, lost = {}, {}, {}, {}, []
    for i, d in enumerate(final.drone_ids):
        obs = [ep.observations[d][t] for t in sorted(ep.observations[d])]
        xy = np.array([[o.position.x, o.position.y] for o in obs]).reshape(-1, 2)
        distance[d] = _path_length(xy)
        used[d] = float(start_budget[d] - obs[-1].budget_remaining) if obs else 0.0
        cells[d] = [int(o.cell) for o in obs]
        moves[d] = max(sum(1 for o in obs if not o.landed) - 1, 0)
        if not final.active[i] and not (obs and obs[-1].landed):
            lost.append(d)
    return {'distance_flown_m': distance, 'budget_used_m': used, 'lost': lost,
            'moves': moves, 'cells_sensed': cells}


def summarize_episode(ep: Episode, truth: np.ndarray, x_b: np.ndarray, params: dict,
                      seed: int) -> dict:
    """One episode of summary.json (check_complete passed): MAE per slot, rewards, flights."""
    steps = sorted(ep.states)
    final = ep.states[steps[-1]]
    mae = [float(np.mean(np.abs(map_values(ep.states[t].analysis) - truth))) for t in steps]
    team = [float(ep.rewards[t].team_reward) for t in steps[1:]]
    rewards = {d: 0.0 for d in final.drone_ids}
    for t in steps[1:]:
        r = ep.rewards[t]
        for d, v in zip(r.drone_ids, r.rewards):
            rewards[d] = rewards.get(d, 0.0) + float(v)
    scheme = ep.rewards[steps[1]].scheme if len(steps) > 1 else params['scheme']
    mae_b = float(np.mean(np.abs(x_b - truth)))
    flights = _flights(ep, final)
    return {
        'episode': ep.episode, 'steps': steps[-1], 'seed': seed,
        'scheme': scheme, 'bias': params['bias'], 'alpha': params['alpha'],
        'delta_per_m': params['delta'],
        'mae_analysis_ppm': mae[-1], 'mae_background_ppm': mae_b,
        'mae_reduction': 1.0 - mae[-1] / mae_b if mae_b > 0 else None,
        'mean_variance_ppm2': float(np.mean(map_values(final.variance))),
        'distance_flown_m': flights['distance_flown_m'],
        'budget_used_m': flights['budget_used_m'],
        'rewards': rewards, 'team_reward_sum': float(np.sum(team)),
        'reward_unit': '1 (dimensionless)' if scheme.startswith('gt_') else 'ppm',
        'lost': flights['lost'], 'start_cells': [int(c) for c in ep.start.start_cells],
        'moves': flights['moves'], 'cells_sensed': flights['cells_sensed'],
        'mae_analysis_per_step_ppm': mae, 'team_reward_per_step': team,
    }


def summarize(recording: Recording, truth: np.ndarray, params: dict, mission: dict,
              facts: dict) -> dict:
    """summary.json's 'mission' and 'episodes' (check_complete passed).

    mission: the run's mode, n_drones, episodes, seed, time_scale and scenario (name);
    params: the assimilator's parameters (scheme, bias, alpha, delta, K, v0, budgets);
    facts: how it ran (ROS domain, runner status...), appended to the mission as given.
    """
    x_b, grid = map_values(recording.background), recording.grid
    summaries = [summarize_episode(recording.episodes[e], truth, x_b, params, mission['seed'])
                 for e in range(mission['episodes'])]
    head = {k: mission[k] for k in ('mode', 'n_drones', 'episodes', 'seed', 'vehicle',
                                    'time_scale')}
    return {'mission': {
        **head, 'scheme': summaries[0]['scheme'], 'bias': params['bias'],
        'alpha': params['alpha'], 'delta_per_m': params['delta'], 'K': params['K'],
        'v0_ppm2': params['v0'], 'budget_m': params['budgets'], 'scenario': mission['scenario'],
        'grid': {'width': grid.width, 'height': grid.height, 'resolution_m': grid.resolution},
        **facts}, 'episodes': summaries}


def result_line(summaries: list) -> str:
    """The one line `make demo` ends with."""
    parts = []
    for s in summaries:
        flown = '/'.join(f'{v:.0f}' for v in s['distance_flown_m'].values())
        parts.append(f"episode {s['episode']}: {s['steps']} slots, MAE(x_a) "
                     f"{s['mae_analysis_ppm']:.3g} ppm vs MAE(x_b) "
                     f"{s['mae_background_ppm']:.3g} ppm "
                     f"({-100 * (s['mae_reduction'] or 0):+.0f}%), flown {flown} m, "
                     f"lost {', '.join(s['lost']) or 'none'}")
    s0 = summaries[0]
    return (f"result: {'; '.join(parts)} [scheme {s0['scheme']}, bias {s0['bias']}, alpha "
            f"{s0['alpha']}, delta {s0['delta_per_m']} /m, seed {s0['seed']}]")
