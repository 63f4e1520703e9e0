"""Replay a mission recording into the demo's summary and pictures.

    python -m smog_bringup.replay RECORDING.mcap [--out DIR] [--keystore DIR]

`make demo` writes its own outputs with write_recording_report() from its recording once it
is closed, so a replay of the demo's mission.mcap writes the same summary.json, maps.png and
convergence.png, and the same geo-referenced outputs of the last episode (the one maps.png
shows; geo_outputs.py): analysis.tif and variance.tif (GeoTIFF: its final analysis x_a and
posterior variance, in a Transverse Mercator at the mission's map_origin) and tracks.geojson
(WGS-84 lon/lat: each drone's track of sensed cells, and a Point per reading), listed in
summary['georeference'] with the map_origin and the CRS. The map_origin is the recording's
(MISSION's mission.map_origin, the mission launch file's map_origin argument; with SITL
vehicles where they fly, with simulated drones where the map nominally lies); a recording
that names none (made before it was recorded) is geo-referenced at the launch file's
default, and summary['georeference']['from'] says so.
What the numbers need besides the messages is in the recording itself:
metadata record MISSION (the mission and the assimilator's parameters; written first, so a
file cut short keeps it) and RUN (how it ran; written last). A recording without them (made
by another recorder) is reported with the launch file's defaults, and says so.

Every message is checked against the mission keystore's public keys first (verifier(); the
keystore the recording's MISSION record names, or --keystore): only messages that prove their
sender are reported, and summary['authentication'] says how many did not. Without a keystore
nothing is checked, and the summary says so.

A damaged file (cut short, corrupt) is read as far as it goes: the report is made of the
messages before the damage, and says how many were readable.

Exit status: 0 for a whole recording of a whole mission; 1 when the file is damaged or not a
recording, or the mission in it is incomplete (what could be written is written); 2 on bad
arguments (a recording that does not exist).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Callable
from types import SimpleNamespace
from typing import Optional

from smog_common import topics

from . import geo_outputs, plots, report

MISSION, RUN = 'smog_mission', 'smog_run'
PREFIX = 'smog replay:'
# The outputs, beside the recording's name in summary['files'].
FILES = {'summary': 'summary.json', 'maps': 'maps.png', 'convergence': 'convergence.png'}
# Every output of a report: FILES and the geo-referenced ones (summary['georeference']).
OUTPUTS = {**FILES, **geo_outputs.FILES}


class ReplayError(Exception):
    """Nothing could be reported from the recording."""


def mission_record(mission: dict, params: dict) -> dict[str, str]:
    """Metadata record MISSION: the mission (mode, n_drones, episodes, seed, time_scale,
    vehicle, map_origin) and the assimilator's parameters."""
    return {'json': json.dumps({'mission': mission, 'params': params})}


def run_record(facts: dict) -> dict[str, str]:
    """Metadata record RUN: how the mission ran (summary.json's facts in 'mission')."""
    return {'json': json.dumps(facts)}


def _record(contents: report.RecordingContents, name: str):
    try:
        return json.loads(contents.metadata[name]['json'])
    except (KeyError, TypeError, ValueError):
        return None


def _whole(kind: dict, value) -> bool:
    """value is a dict with every key of kind, of its type (int, number, str, list)."""
    number = (int, float)
    types = {int: int, float: number, str: str, list: list}
    return isinstance(value, dict) and all(
        k in value and isinstance(value[k], types[t]) and not isinstance(value[k], bool)
        for k, t in kind.items())


# What the report computes with, from MISSION's two parts.
_MISSION = {'mode': str, 'n_drones': int, 'episodes': int, 'seed': int, 'time_scale': float,
            'vehicle': str}
_PARAMS = {'scenario': str, 'scheme': str, 'bias': str, 'alpha': float, 'delta': float,
           'K': int, 'v0': float, 'budgets': list, 'n_drones': int, 'max_missed': int,
           'seed': int}


def _describe(contents: report.RecordingContents, warn) -> tuple[Optional[dict], dict, dict]:
    """(mission or None, params, facts) of a recording, from its metadata records."""
    described, facts = _record(contents, MISSION), _record(contents, RUN)
    described = described if isinstance(described, dict) else {}
    mission, params = described.get('mission'), described.get('params')
    if not _whole(_PARAMS, params):
        from .launch_main import assimilator_parameters
        warn(f'the recording has no whole {MISSION} metadata record (not written by the '
             'demo?): reporting it with the launch file\'s defaults')
        mission, params = None, assimilator_parameters({})
    if not isinstance(facts, dict):
        warn(f'the recording has no {RUN} metadata record (the mission did not end, or the '
             'file is cut short): its run facts are left out')
    return (mission if _whole(_MISSION, mission) and mission['episodes'] >= 0 else None,
            params, facts if isinstance(facts, dict) else {})


def _inferred(recording: report.Recording, params: dict) -> dict:
    # A recording without MISSION: what its messages say.
    ids = next((ep.ids for ep in recording.episodes.values()), ())
    return {'mode': None, 'n_drones': len(ids), 'episodes': len(recording.episodes),
            'seed': params['seed'], 'time_scale': None, 'vehicle': None}


def verifier(keystore_dir: str) -> Callable[[str, bytes], Optional[str]]:
    """verify(topic, serialized message) -> None, or why it does not prove its sender: the
    check every node makes (smog_common.auth), against the keystore's trust file."""
    from rclpy.serialization import deserialize_message

    from smog_common.auth import Verifier
    from smog_common.keystore import load_trust
    from smog_msgs.msg import (
        DroneStatus,
        EpisodeStart,
        GlobalState,
        Observation,
        PollutionMap,
        RewardSplit,
    )
    check = Verifier(load_trust(keystore_dir))
    types = {topics.GLOBAL_STATE: GlobalState, topics.REWARDS: RewardSplit,
             topics.EPISODE_START: EpisodeStart, topics.BACKGROUND: PollutionMap,
             topics.OBSERVATION: Observation, topics.DRONE_STATUS: DroneStatus}

    def verify(topic: str, data: bytes) -> Optional[str]:
        kind = types.get(topic) or types.get(topic.rsplit('/', 1)[-1])
        try:
            msg = deserialize_message(bytes(data), kind)
        except RuntimeError as exc:   # rclpy's RMWError: not a message of its topic's type
            return f'not a {kind.__name__}: {exc}'
        verdict = check.judge(topic, msg)
        if not verdict.accepted:
            return verdict.reason
        check.taken(topic, msg)   # what the mission's nodes took (a recording holds no more)
        return None
    return verify


def _keystore_of(contents: report.RecordingContents, given: Optional[str], warn) -> Optional[str]:
    described = _record(contents, MISSION)
    named = (described.get('mission') or {}).get('keystore') if isinstance(described, dict) \
        else None
    root = given or named
    if root and os.path.isfile(os.path.join(root, 'trust.json')):
        return root
    warn('signatures not checked: ' + (f'keystore {root!r} has no trust.json' if root else
                                       'no keystore (give --keystore DIR)'))
    return None


def _map_origin(contents: report.RecordingContents, warn) -> tuple[Optional[tuple], str]:
    """(map_origin or None, where it comes from) of a recording: MISSION's, else the launch
    file's default."""
    described = _record(contents, MISSION)
    mission = described.get('mission') if isinstance(described, dict) else None
    given = mission.get('map_origin') if isinstance(mission, dict) else None
    why = 'the recording names none'
    if given is not None:
        try:
            return geo_outputs.parse_origin(given), 'recording'
        except ValueError as exc:
            why = f"the recording's {exc}"
            warn(f"{why}: geo-referenced at the launch file's default")
    from .launch_main import map_origin
    from .launcher import LaunchError
    try:
        return map_origin({}), f"the launch file's default ({why})"
    except (LaunchError, ValueError) as exc:
        warn(f"no geo-referenced outputs: {why} and the launch file's default is none ({exc})")
        return None, f"none ({why}; the launch file's default: {exc})"


def _georeference(out: str, contents: report.RecordingContents, recording: report.Recording,
                  summary: dict, warn) -> dict:
    """analysis.tif, variance.tif and tracks.geojson of the last episode (maps.png's) in
    out; summary['georeference']."""
    origin, source = _map_origin(contents, warn)
    said = {'map_origin': None if origin is None else
            {'lat': origin.lat, 'lon': origin.lon, 'alt_m': origin.alt},
            'from': source, 'crs': None if origin is None else geo_outputs.proj4(origin),
            'episode': None, 'files': {}}
    if origin is None or not summary['episodes']:
        return said
    from smog_common.convert import map_values
    last = summary['episodes'][-1]
    ep = recording.episodes[last['episode']]
    final = ep.states[last['steps']]
    said['files'] = geo_outputs.write_outputs(
        out, recording.grid, origin, ep.episode, map_values(final.analysis),
        map_values(final.variance), last['cells_sensed'],
        geo_outputs.readings(contents.messages, ep, recording.grid))
    said['episode'] = ep.episode
    return said


def _grid(params: dict):
    """The mission's grid of the assimilator's recorded parameters; None (the default grid,
    or any field file's) for a recording made before the grid was a parameter."""
    from smog_common.mission import mission_grid
    names = ('grid_width', 'grid_height', 'resolution')
    if not all(k in params for k in names):
        return None
    return mission_grid(SimpleNamespace(**{k: params[k] for k in names}))


def write_recording_report(recording_path: str, out: str,
                           warn: Callable[[str], None] = lambda line: None,
                           keystore: Optional[str] = None) -> dict:
    """summary.json, maps.png and convergence.png in ``out`` from a recording, and the last
    episode's analysis.tif, variance.tif and tracks.geojson; the summary.

    Raises OSError when the file cannot be opened, ReplayError when nothing of it can be
    reported. The damage, the messages left out and the missing metadata go to warn(); what
    the mission lacks is report.problems(summary)."""
    from smog_drone_sim.scenario import scenario_from
    contents = report.read_recording(recording_path)
    keys = _keystore_of(contents, keystore, warn) if contents.metadata or contents.read else None
    if keys:
        from smog_common.keystore import KeystoreError
        try:
            contents = report.read_recording(recording_path, verifier(keys))
        except KeystoreError as exc:
            raise ReplayError(str(exc)) from None
    if not contents.read and not contents.metadata:
        raise ReplayError(f'{recording_path} holds no readable message: not an MCAP '
                          f'recording, or cut short at its start ({contents.damage})')
    if contents.damage:
        warn(f'{contents.damage}; reporting the {contents.read} message(s) read before it')
    mission, params, facts = _describe(contents, warn)
    try:
        scenario = scenario_from(params['scenario'] or '', _grid(params))
    except (OSError, ValueError) as exc:
        raise ReplayError(f"the mission's scenario {params['scenario']!r}: {exc}") from None
    recording = report.collect(contents.messages, scenario.grid,
                               mission['episodes'] if mission else None,
                               report.slot_limit(params, scenario.grid))
    mission = dict(mission or _inferred(recording, params), scenario=scenario.name)
    # Duplicates are the protocol's own re-sends (at-least-once): counted, not warned about.
    odd = {k: n for k, n in sorted(recording.ignored.items()) if n and k != 'duplicate'}
    if odd:
        notes = [n for n in recording.notes if not n.endswith('(duplicate)')]
        warn(f'left out {sum(odd.values())} recorded message(s) '
             f'({", ".join(f"{k} {n}" for k, n in odd.items())}):\n  ' + '\n  '.join(notes[:10]))
    summary = report.summarize(recording, scenario.truth, params, mission, facts)
    summary['recording'] = {'messages_read': contents.read, 'damage': contents.damage}
    summary['authentication'] = {'keystore': keys, 'checked': keys is not None,
                                 'unauthenticated': recording.ignored['unauthenticated']}
    written = ['summary'] + (['maps', 'convergence'] if summary['episodes'] else [])
    summary['files'] = {'recording': os.path.basename(recording_path),
                        **{k: FILES[k] for k in written}}
    os.makedirs(out, exist_ok=True)
    paths = {k: os.path.join(out, FILES[k]) for k in written}
    for path in OUTPUTS.values():  # nothing stale from an earlier report can pass for this one
        if os.path.exists(os.path.join(out, path)):
            os.remove(os.path.join(out, path))
    summary['georeference'] = _georeference(out, contents, recording, summary, warn)
    with open(paths['summary'], 'w') as f:
        json.dump(summary, f, indent=1)
    if summary['episodes']:
        plots.draw(paths['maps'], paths['convergence'], recording, scenario.truth, summary)
    return summary


def listing(summary: dict, out: str) -> list[str]:
    """A line per output written, as the demo and the replay print them."""
    files = {**summary['files'], **(summary.get('georeference') or {}).get('files', {})}
    return [f'  {key:<12} {os.path.join(os.path.abspath(out), name)}'
            for key, name in files.items() if key != 'recording']


def parse_args(argv=None):
    p = argparse.ArgumentParser(
        prog='smog-replay', description="Write a mission recording's summary.json, "
        'pictures and geo-referenced maps and tracks, as `make demo` writes them.')
    p.add_argument('recording', help='the MCAP recording (e.g. out/demo/mission.mcap)')
    p.add_argument('--out', default=os.path.join('out', 'replay'),
                   help='output folder (default out/replay)')
    p.add_argument('--keystore', help="the mission keystore whose public keys the messages "
                   "are checked against (default: the one the recording names)")
    a = p.parse_args(argv)
    if not os.path.isfile(a.recording):
        p.error(f'no recording {a.recording!r}')
    return a


def main(argv=None) -> int:
    args = parse_args(argv)

    def warn(line):
        print(f'{PREFIX} warning: {line}', file=sys.stderr, flush=True)
    try:
        summary = write_recording_report(args.recording, args.out, warn, args.keystore)
    except (OSError, ReplayError) as exc:
        print(f'{PREFIX} error: {exc}', file=sys.stderr)
        return 1
    gaps = report.problems(summary)
    for line in gaps:
        warn(line)
    print(f"{PREFIX} {summary['recording']['messages_read']} messages read from "
          f'{args.recording}')
    print('\n'.join(listing(summary, args.out)))
    print(report.result_line(summary['episodes']), flush=True)
    return 1 if summary['recording']['damage'] or gaps else 0


if __name__ == '__main__':
    sys.exit(main())
