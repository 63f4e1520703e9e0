"""The demo's report from a mission recording: the numbers of summary.json (the pictures:
plots.py; both written by replay.write_recording_report, for `make demo` and for a replay).

    contents = read_recording('out/demo/mission.mcap')   # what the file holds, as far as it goes
    recording = collect(contents.messages, grid, episodes=1)
    summary = summarize(recording, truth, params, mission, facts)

Only what the mission accepted is reported: the assimilator's EpisodeStart, GlobalState (the
positions, budgets, active flags, analysis and variance of every slot) and RewardSplit. The
drones' own messages never count in; two are read for what the states cannot say: a landing
observation that agrees with the state of the slot its drone stopped in tells a landing from
a loss, and the drones' status positions draw the paths they flew (the picture only).

With a keystore's trust file (read_recording's `verify`, replay.verifier), every message is
checked against it first, as a node checks it: one that does not prove its sender (unsigned,
forged, altered, of another mission) is left out as 'unauthenticated', whatever it says.

Nothing in a recording is fatal. Each message is checked for its form before its key
(episode, step) is looked at, so a malformed copy never takes the place of the genuine one; a
key keeps its first copy, as the nodes do. What is left out is counted by kind (IGNORED) in
Recording.ignored, summary.json's 'ignored', with a line each in Recording.notes; the slots an
episode lacks are listed in its 'missing'.

Pure: the MCAP is decoded by mcap-ros2-support (as Foxglove reads it), not by rclpy.
"""
from __future__ import annotations

import collections
import math
import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from smog_assimilator.assimilation import SCHEMES
from smog_common import topics
from smog_common.convert import map_grid, map_values
from smog_common.grid import Grid
from smog_common.state_form import StateIn, state_problem

__all__ = ['IGNORED', 'RecordedEpisode', 'Recording', 'RecordingContents', 'Unproven', 'collect',
           'problems', 'read_recording', 'result_line', 'slot_limit', 'summarize',
           'summarize_episode']

# Why a message is left out, as summary.json counts them:
IGNORED = {
    'unauthenticated': 'it does not prove its sender against the mission keystore (unsigned, '
                       'forged, altered or of another mission)',
    'undecodable': 'its bytes are not a message of its topic type',
    'malformed': 'not well formed (sizes, cells, values, drone ids)',
    'duplicate': 'an exact repeat of a message kept for its key (an at-least-once resend)',
    'conflicting': 'a key already kept with other contents (the first copy is kept)',
    'orphan': 'well formed, but of no slot of the mission (an episode not flown, a step after '
              'the final state or past slot_limit, an episode without any global state)',
}


@dataclass
class RecordedEpisode:
    """One episode as the assimilator published it: keyed messages, first copy kept."""

    episode: int
    ids: Optional[tuple] = None                      # its drones, from its first message
    start: object = None                             # EpisodeStart
    states: dict = field(default_factory=dict)       # step -> GlobalState
    rewards: dict = field(default_factory=dict)      # step -> RewardSplit
    final: Optional[int] = None                      # step of its first done state
    # drone -> {(step, cell)} of its landing observations
    landings: dict = field(default_factory=lambda: collections.defaultdict(set))
    # drone -> [(x, y)] from its status in arrival order: where it really flew (a vehicle's
    # own reports over MAVLink; the simulated drone's interpolated flight).
    paths: dict = field(default_factory=lambda: collections.defaultdict(list))


@dataclass
class Recording:
    grid: Grid
    slots: Optional[int] = None                      # slot_limit: later steps are orphans
    background: Optional[np.ndarray] = None          # x_b, the first well-formed map
    episodes: dict = field(default_factory=dict)     # episode -> RecordedEpisode (has a state)
    ignored: collections.Counter = field(default_factory=collections.Counter)  # kind -> n
    notes: list = field(default_factory=list)        # one line per message left out

    def ignore(self, kind: str, what: str, why: str):
        self.ignored[kind] += 1
        self.notes.append(f'{what}: {why} ({kind})')


# ------------------------------------------------------------------------------ reading

@dataclass(frozen=True)
class Unproven:
    """A recorded message refused by the keystore check, in place of the message."""

    reason: str


@dataclass
class RecordingContents:
    """What could be read of a recording: (topic, message) of the report's topics in file
    order (None for a message that could not be decoded), the metadata records (name ->
    {key: value}), how many messages were read, and why reading stopped early (None: the
    whole file was read)."""

    messages: list
    metadata: dict
    read: int = 0
    damage: Optional[str] = None


def _kind(topic: str) -> Optional[str]:
    """What a topic carries for the report, None for topics it does not read."""
    if topic in (topics.GLOBAL_STATE, topics.REWARDS, topics.EPISODE_START, topics.BACKGROUND):
        return topic
    name = topic.rsplit('/', 1)[-1]
    if topic.count('/') == 2 and name in (topics.OBSERVATION, topics.DRONE_STATUS):
        return name
    return None


def read_recording(path, verify=None) -> RecordingContents:
    """The report's messages of an MCAP mission recording, read in file order (the order the
    recorder received them) as far as the file goes; OSError if it cannot be opened.
    verify(topic, data) -> None, or why the serialized message does not prove its sender
    (it is then an Unproven)."""
    from mcap.reader import NonSeekingReader
    from mcap_ros2.decoder import DecoderFactory
    decoders, factory = {}, DecoderFactory()
    contents = RecordingContents([], {})
    size = os.path.getsize(path)
    with open(path, 'rb') as f:
        try:
            # Metadata first: the demo writes the mission's at the start, where a cut file
            # still has it.
            for record in NonSeekingReader(f).iter_metadata():
                contents.metadata[record.name] = dict(record.metadata)
        except Exception:   # the message pass below says where the file breaks
            pass
        f.seek(0)
        try:
            for schema, channel, message in NonSeekingReader(f, validate_crcs=True) \
                    .iter_messages(log_time_order=False):
                contents.read += 1
                if not _kind(channel.topic):
                    continue
                why = verify(channel.topic, message.data) if verify else None
                contents.messages.append((channel.topic, Unproven(why) if why else _decode(
                    decoders, factory, schema, channel, message.data)))
        # A damaged file raises whatever its parser trips on (a short read, a CRC, a bad
        # record): what was read stands.
        except Exception as exc:
            contents.damage = (f'the file is damaged after {contents.read} message(s) of its '
                               f'{size} bytes: {exc!r}')
    return contents


def _decode(decoders, factory, schema, channel, data):
    key = channel.id
    if key not in decoders:
        try:
            decoders[key] = factory.decoder_for(channel.message_encoding, schema)
        except Exception:   # a schema the decoder cannot read: undecodable
            decoders[key] = None
    try:
        return decoders[key](data) if decoders[key] else None
    except Exception:       # truncated or forged bytes
        return None


def slot_limit(params: dict, grid: Grid) -> int:
    """The most slots an episode of the mission can have. A slot moves a drone at least one
    cell (paid from its budget: at least half a cell of it, for a vehicle's real distance), or
    lands one, or is missed by every drone, which they survive max_missed times in a row."""
    n = params['n_drones']
    budgets = np.broadcast_to(np.asarray(params['budgets'], np.float64), (n,))
    moves = int(np.sum(budgets // (grid.resolution / 2)))
    return (moves + n + 1) * (params['max_missed'] + 1)


def collect(messages: Iterable[tuple[str, object]], grid: Grid,
            episodes: Optional[int] = None, slots: Optional[int] = None) -> Recording:
    """A Recording of (topic, message) pairs in arrival order, on the mission's map; with
    ``episodes``, only episodes 0 .. episodes - 1 are the mission's, with ``slots``
    (slot_limit) only steps up to it. Other topics are ignored."""
    recording, landings = Recording(grid, slots), collections.defaultdict(set)
    current = None  # statuses carry no episode: they belong to the latest episode started
    for topic, m in messages:
        kind = _kind(topic)
        if kind is None:
            continue
        what = _label(topic, m)
        if isinstance(m, Unproven):
            recording.ignore('unauthenticated', what, m.reason)
            continue
        if m is None:
            recording.ignore('undecodable', what, 'could not be decoded')
            continue
        if kind == topics.OBSERVATION and not getattr(m, 'landed', True):
            continue            # only landings are read
        try:
            why = _CHECKS[kind](m, topic, grid)
        except (AttributeError, TypeError, ValueError, OverflowError) as exc:
            why = f'not a message of its topic type ({exc})'
        if why:
            recording.ignore('malformed', what, why)
        elif kind == topics.BACKGROUND:
            values = map_values(m)
            if recording.background is None:
                recording.background = values
            else:
                _repeat(recording, what, np.array_equal(values, recording.background))
        elif kind == topics.OBSERVATION:
            landings[(m.episode, m.drone_id)].add((m.step, m.cell))
        elif kind == topics.DRONE_STATUS:
            # Drawn only: a position unknown (NaN) or off the map is no point of a path.
            if current is not None and _on_map(m.position, grid):
                current.paths[m.drone_id].append((m.position.x, m.position.y))
        else:
            started = _keep(recording, kind, m, what)
            current = started or current
    _settle(recording, episodes, landings)
    return recording


def _label(topic, m) -> str:
    keys = ', '.join(f'{k} {getattr(m, k)}' for k in ('episode', 'step') if hasattr(m, k))
    return f'{topic}{f" ({keys})" if keys else ""}'


def _repeat(recording: Recording, what: str, same: bool):
    if same:
        recording.ignore('duplicate', what, 'repeats the message kept for its key')
    else:
        recording.ignore('conflicting', what, 'its key is kept with other contents')


def _keep(recording: Recording, kind: str, m, what: str) -> Optional[RecordedEpisode]:
    """Keep an assimilator message by its key; the RecordedEpisode an EpisodeStart started."""
    ep = recording.episodes.get(m.episode) or RecordedEpisode(m.episode)
    ids = tuple(m.drone_ids)
    if ep.ids is not None and ids != ep.ids:
        recording.ignore('conflicting', what, f'drones {list(ids)}, the episode has '
                                              f'{list(ep.ids)}')
        return None
    if kind == topics.EPISODE_START:
        kept, by_step = ep.start, None
    elif recording.slots is not None and m.step > recording.slots:
        recording.ignore('orphan', what, f'past the {recording.slots} slots an episode of the '
                                         'mission can have')
        return None
    else:
        by_step = ep.states if kind == topics.GLOBAL_STATE else ep.rewards
        kept = by_step.get(m.step)
        if kind == topics.GLOBAL_STATE and m.done and kept is None:
            if ep.final is not None and m.step != ep.final:
                recording.ignore('conflicting', what, f'a second final state (the first: '
                                                      f'step {ep.final})')
                return None
            ep.final = m.step
    if kept is not None:
        _repeat(recording, what, kept == m)
        return None
    recording.episodes[m.episode], ep.ids = ep, ids
    if by_step is None:
        ep.start = m
        return ep
    by_step[m.step] = m
    return None


def _settle(recording: Recording, episodes: Optional[int], landings: dict):
    # What no slot of the mission holds is an orphan: an episode out of the mission's range
    # or without a global state, a state or reward after the episode's final state.
    for e, ep in sorted(recording.episodes.items()):
        if not ep.states or (episodes is not None and not 0 <= e < episodes):
            why = (f'episode {e} is not one of the mission\'s {episodes}' if ep.states
                   else f'episode {e} has no global state')
            for name, n in (('EpisodeStart', int(ep.start is not None)),
                            ('global state', len(ep.states)), ('RewardSplit', len(ep.rewards))):
                for _ in range(n):
                    recording.ignore('orphan', f'{name} (episode {e})', why)
            del recording.episodes[e]
            continue
        last = ep.final if ep.final is not None else max(ep.states)
        for name, by_step in (('/smog/global_state', ep.states), ('/smog/rewards', ep.rewards)):
            for t in sorted(t for t in by_step if t > last):
                del by_step[t]
                recording.ignore('orphan', f'{name} (episode {e}, step {t})',
                                 f'after the last state of the episode (step {last})')
        for d in ep.ids:
            ep.landings[d] = landings.get((e, d), set())


def _map_grid(m) -> Optional[Grid]:
    try:
        return map_grid(m)
    except (TypeError, ValueError):
        return None


def _finite(*values) -> bool:
    return all(math.isfinite(v) for v in values)


def _on_map(p, grid) -> bool:
    x0, x1, y0, y1 = grid.extent
    return _finite(p.x, p.y) and x0 <= p.x <= x1 and y0 <= p.y <= y1


def _check_ids(ids) -> Optional[str]:
    if not ids or len(set(ids)) != len(ids):
        return f'drone_ids {list(ids)} are empty or repeat one'
    return None


def _check_background(m, topic, grid) -> Optional[str]:
    if _map_grid(m) != grid or len(m.data) != grid.n:
        return f'its map is not the mission\'s {grid.width} x {grid.height} map'
    if not np.all(np.isfinite(map_values(m))):
        return 'its map has values that are not finite'
    return None


def _check_state(m, topic, grid) -> Optional[str]:
    # The nodes' check (smog_common/state_form.py), on the mission's grid.
    try:
        why = state_problem(StateIn.from_msg(m, grid.n), grid)
    except ValueError as exc:   # fields not one per drone, a map it cannot convert
        return str(exc)
    # Only the report reads lost (none in a recording made before it).
    if why is None and len(getattr(m, 'lost', ())) not in (0, len(m.drone_ids)):
        return 'lost differs in length from drone_ids'
    return why


def _check_rewards(m, topic, grid) -> Optional[str]:
    if m.step < 1:
        return 'rewards belong to slots >= 1'
    if m.scheme not in SCHEMES:
        return f'scheme {m.scheme!r} is not one of {SCHEMES}'
    if len(m.drone_ids) != len(m.rewards):
        return 'drone_ids and rewards differ in length'
    return _check_ids(m.drone_ids) or (None if _finite(m.team_reward, *m.rewards)
                                       else 'a reward is not finite')


def _check_start(m, topic, grid) -> Optional[str]:
    if not len(m.drone_ids) == len(m.start_cells) == len(m.budgets):
        return 'drone_ids, start_cells and budgets differ in length'
    if any(c >= grid.n for c in m.start_cells):
        return f'a start cell outside the {grid.n}-cell map'
    if not (_finite(*m.budgets) and min(m.budgets, default=0) >= 0):
        return 'a budget that is not finite and >= 0'
    return _check_ids(m.drone_ids)


def _check_drone(m, topic) -> Optional[str]:
    owner = topic.split('/')[1]
    return None if m.drone_id == owner else f"{m.drone_id!r}'s message on {owner}'s topic"


def _check_observation(m, topic, grid) -> Optional[str]:
    if m.cell >= grid.n:
        return f'cell {m.cell} outside the {grid.n}-cell map'
    return _check_drone(m, topic)


# kind -> check(message, topic, grid): why the report leaves the message out, or None.
_CHECKS = {topics.BACKGROUND: _check_background, topics.GLOBAL_STATE: _check_state,
           topics.REWARDS: _check_rewards, topics.EPISODE_START: _check_start,
           topics.OBSERVATION: _check_observation,
           topics.DRONE_STATUS: lambda m, topic, grid: _check_drone(m, topic)}


# ------------------------------------------------------------------------------ summary

def _path_length(xy: np.ndarray) -> float:
    return float(np.hypot(*np.diff(xy, axis=0).T).sum()) if len(xy) > 1 else 0.0


def _spans(steps) -> str:
    """'3-5, 9' of sorted steps."""
    runs = []
    for t in steps:
        if runs and t == runs[-1][1] + 1:
            runs[-1][1] = t
        else:
            runs.append([t, t])
    return ', '.join(f'{a}-{b}' if b > a else f'{a}' for a, b in runs)


def _missing(ep: RecordedEpisode, last: int) -> list[str]:
    missing = [] if ep.start is not None else ['its EpisodeStart']
    for what, by_step, first in (('global states', ep.states, 0), ('rewards', ep.rewards, 1)):
        gaps = [t for t in range(first, last + 1) if t not in by_step]
        if gaps:
            missing.append(f'the {what} of steps {_spans(gaps)}')
    if ep.final is None:
        missing.append('its final (done) state')
    return missing


def _flights(ep: RecordedEpisode, grid: Grid, steps: list) -> dict:
    # Per drone, from the accepted states: distance between its positions, budget used,
    # the cells it sensed, moves; and the lost (inactive without a landing that agrees).
    first = ep.states[steps[0]]
    start_cells = (list(ep.start.start_cells) if ep.start is not None else
                   [grid.cell_of(p.x, p.y) for p in first.positions] if steps[0] == 0 else None)
    budgets = ep.start.budgets if ep.start is not None else first.budgets
    final = ep.states[steps[-1]]
    distance, used, cells, moves, lost = {}, {}, {}, {}, []
    for i, d in enumerate(ep.ids):
        xy = np.array([[ep.states[t].positions[i].x, ep.states[t].positions[i].y]
                       for t in steps])
        track = [int(c) for c in grid.cell_of(xy[:, 0], xy[:, 1])]
        active = [bool(ep.states[t].active[i]) for t in steps]
        if start_cells is not None and steps[0] > 0:   # state 0 missing: start where planned
            xy = np.vstack([grid.centre(int(start_cells[i])), xy])
            track, active = [int(start_cells[i])] + track, [active[0]] + active
        sensed = [c for k, c in enumerate(track)
                  if active[k] and (k == 0 or c != track[k - 1])]
        distance[d] = _path_length(xy)
        used[d] = float(budgets[i] - final.budgets[i])
        cells[d], moves[d] = sensed, max(len(sensed) - 1, 0)
        # The state says who is lost; a recording made before it did: the landings tell.
        said = getattr(final, 'lost', ())
        if (said[i] if len(said) else
                not final.active[i] and not _landed(ep, grid, d, i, steps)):
            lost.append(d)
    return {'distance_flown_m': distance, 'budget_used_m': used, 'lost': lost,
            'start_cells': None if start_cells is None else [int(c) for c in start_cells],
            'moves': moves, 'cells_sensed': cells}


def _landed(ep: RecordedEpisode, grid: Grid, d: str, i: int, steps: list) -> bool:
    # The drone said it landed in the slot where the states see it stop, in the cell they
    # have it in then (a landed drone stays where it landed).
    on = [t for t in steps if ep.states[t].active[i]]
    off = next(t for t in steps if not ep.states[t].active[i])
    p = ep.states[off].positions[i]
    cell, after = grid.cell_of(p.x, p.y), on[-1] if on else -1
    return any(after < t <= off and c == cell for t, c in ep.landings[d])


def summarize_episode(ep: RecordedEpisode, grid: Grid, truth: np.ndarray,
                      x_b: Optional[np.ndarray], params: dict, seed: int) -> dict:
    """One episode of summary.json: MAE per slot, rewards, flights; None where the recording
    lacks a slot (listed in 'missing')."""
    steps = sorted(ep.states)
    last = steps[-1]
    final = ep.states[last]
    mae = [float(np.mean(np.abs(map_values(ep.states[t].analysis) - truth)))
           if t in ep.states else None for t in range(last + 1)]
    team = [float(ep.rewards[t].team_reward) if t in ep.rewards else None
            for t in range(1, last + 1)]
    rewards = {d: 0.0 for d in ep.ids}
    for t in sorted(ep.rewards):
        for d, v in zip(ep.rewards[t].drone_ids, ep.rewards[t].rewards):
            rewards[d] += float(v)
    scheme = ep.rewards[min(ep.rewards)].scheme if ep.rewards else params['scheme']
    mae_b = None if x_b is None else float(np.mean(np.abs(x_b - truth)))
    flights = _flights(ep, grid, steps)
    missing = _missing(ep, last)
    return {
        'episode': ep.episode, 'complete': not missing, 'steps': last, 'seed': seed,
        'scheme': scheme, 'bias': params['bias'], 'alpha': params['alpha'],
        'delta_per_m': params['delta'],
        'mae_analysis_ppm': mae[-1], 'mae_background_ppm': mae_b,
        'mae_reduction': 1.0 - mae[-1] / mae_b if mae_b else None,
        'mean_variance_ppm2': float(np.mean(map_values(final.variance))),
        'distance_flown_m': flights['distance_flown_m'],
        'budget_used_m': flights['budget_used_m'],
        'rewards': rewards, 'team_reward_sum': float(sum(r for r in team if r is not None)),
        'reward_unit': '1 (dimensionless)' if scheme.startswith('gt_') else 'ppm',
        'lost': flights['lost'], 'start_cells': flights['start_cells'],
        'moves': flights['moves'], 'cells_sensed': flights['cells_sensed'],
        'mae_analysis_per_step_ppm': mae, 'team_reward_per_step': team, 'missing': missing,
    }


def summarize(recording: Recording, truth: np.ndarray, params: dict, mission: dict,
              facts: dict) -> dict:
    """summary.json's 'mission', 'episodes' (those recorded), 'missing_episodes' and
    'ignored' (messages left out, by kind).

    mission: the run's mode, n_drones, episodes, seed, vehicle, time_scale and scenario
    (name); params: the assimilator's parameters (scheme, bias, alpha, delta, K, v0,
    budgets); facts: how it ran (ROS domain, runner status...), appended to the mission.
    """
    grid = recording.grid
    summaries = [summarize_episode(ep, grid, truth, recording.background, params,
                                   mission['seed'])
                 for _, ep in sorted(recording.episodes.items())]
    head = {k: mission[k] for k in ('mode', 'n_drones', 'episodes', 'seed', 'vehicle',
                                    'time_scale')}
    return {'mission': {
        **head, 'scheme': summaries[0]['scheme'] if summaries else params['scheme'],
        'bias': params['bias'], 'alpha': params['alpha'], 'delta_per_m': params['delta'],
        'K': params['K'], 'v0_ppm2': params['v0'], 'budget_m': params['budgets'],
        'scenario': mission['scenario'],
        'grid': {'width': grid.width, 'height': grid.height, 'resolution_m': grid.resolution},
        **facts},
        'episodes': summaries,
        'missing_episodes': [e for e in range(mission['episodes'] or 0)
                             if e not in recording.episodes],
        'ignored': {kind: recording.ignored[kind] for kind in IGNORED}}


def problems(summary: dict) -> list[str]:
    """What keeps the summary from being a whole mission's, a line each (none: whole)."""
    lines = [f"the recording has no global state of episode {e}"
             for e in summary['missing_episodes']]
    if not summary['episodes'] and not lines:
        lines.append('the recording has no global state')
    lines += [f"episode {s['episode']}: the recording misses {', '.join(s['missing'])}"
              for s in summary['episodes'] if s['missing']]
    return lines


def result_line(summaries: list) -> str:
    """The one line `make demo` ends with."""
    if not summaries:
        return 'result: no episode was recorded'
    parts = []
    for s in summaries:
        flown = '/'.join(f'{v:.0f}' for v in s['distance_flown_m'].values())
        background = ('(no background recorded)' if s['mae_background_ppm'] is None else
                      f"vs MAE(x_b) {s['mae_background_ppm']:.3g} ppm "
                      f"({-100 * (s['mae_reduction'] or 0):+.0f}%)")
        parts.append(f"episode {s['episode']}: {s['steps']} slots"
                     f"{'' if s['complete'] else ' (incomplete)'}, MAE(x_a) "
                     f"{s['mae_analysis_ppm']:.3g} ppm {background}, flown {flown} m, "
                     f"lost {', '.join(s['lost']) or 'none'}")
    s0 = summaries[0]
    return (f"result: {'; '.join(parts)} [scheme {s0['scheme']}, bias {s0['bias']}, alpha "
            f"{s0['alpha']}, delta {s0['delta_per_m']} /m, seed {s0['seed']}]")
