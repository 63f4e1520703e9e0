"""`make demo` end to end: the mission over ROS 2 through the launch runner, its MCAP recording
(read back with the mcap-ros2-support decoder), the summary and the pictures, which a replay
of the recording writes again; and how a mission that cannot finish, stalls or cannot start
ends."""
import json
import os
import re
import subprocess
import sys
import time

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from smog_drone_sim.scenario import scenario_from

N = 3
TOPICS = {'/smog/global_state', '/smog/rewards', '/smog/episode_start', '/smog/analysis',
          '/smog/variance', '/smog/background', '/diagnostics'} | {
    f'/drone_{i}/{t}' for i in range(N) for t in ('waypoint', 'observation', 'status')}


def _demo(out, *extra, timeout=300):
    env = dict(os.environ)
    env.pop('ROS_DOMAIN_ID', None)             # the demo picks a private one
    return subprocess.run([sys.executable, '-m', 'smog_bringup.demo', '--mode', 'random',
                           '--out', str(out), *extra], capture_output=True, text=True,
                          timeout=timeout, env=env)


@pytest.fixture(scope='module')
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp('demo') / 'tmp'
    run = _demo(out, '--seed', '4')
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    return out, run


def test_summary_is_consistent(demo):
    out, run = demo
    summary = json.load(open(out / 'summary.json'))
    mission, (ep,) = summary['mission'], summary['episodes']
    assert (mission['mode'], mission['n_drones'], mission['seed']) == ('random', N, 4)
    assert ep['steps'] > 1 and ep['seed'] == 4
    assert 0 < ep['mae_analysis_ppm'] < ep['mae_background_ppm']
    assert ep['mae_analysis_per_step_ppm'][-1] == ep['mae_analysis_ppm']
    assert len(ep['mae_analysis_per_step_ppm']) == ep['steps'] + 1
    assert len(ep['team_reward_per_step']) == ep['steps']
    assert ep['team_reward_sum'] == pytest.approx(sum(ep['team_reward_per_step']))
    ids = [f'drone_{i}' for i in range(N)]
    assert list(ep['distance_flown_m']) == list(ep['rewards']) == ids
    for d in ids:   # budget cost = distance flown (paper eq. 3): two independent accounts agree
        assert 0 < ep['distance_flown_m'][d] <= 2000.0
        assert ep['distance_flown_m'][d] == pytest.approx(ep['budget_used_m'][d], rel=1e-9)
        assert np.isfinite(ep['rewards'][d])
    assert ep['lost'] == [] and ep['complete'] and summary['missing_episodes'] == []
    assert summary['recording']['damage'] is None and summary['recording']['messages_read'] > 0
    assert set(summary['ignored']) == {'unauthenticated', 'undecodable', 'malformed',
                                       'duplicate', 'conflicting', 'orphan'}
    assert (ep['scheme'], ep['bias'], ep['alpha'], ep['delta_per_m']) == \
        ('difference', 'over', 0.3, 0.014)
    # what it prints: where everything is, and a one-line result
    for name in ('mission.mcap', 'summary.json', 'maps.png', 'convergence.png'):
        assert str(out / name) in run.stdout
    result = [line for line in run.stdout.splitlines() if line.startswith('result:')]
    assert len(result) == 1 and f"{ep['steps']} slots" in result[0]
    assert 'bias over' in result[0] and 'delta 0.014' in result[0]
    assert 'Traceback' not in run.stdout + run.stderr


def test_recording_holds_every_slot_in_order(demo):
    out, _ = demo
    summary = json.load(open(out / 'summary.json'))
    (ep,) = summary['episodes']
    with open(out / 'mission.mcap', 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        header, info = reader.get_header(), reader.get_summary()
        states, rewards = [], []
        for _, channel, _, msg in reader.iter_decoded_messages(
                topics=['/smog/global_state', '/smog/rewards'], log_time_order=True):
            (states if channel.topic == '/smog/global_state' else rewards).append(msg)
    # A slot that waits has its state said again (at-least-once): the same message.
    first = {}
    for s in states:
        assert first.setdefault((s.episode, s.step), s) == s
    states = list(first.values())
    assert header.profile == 'ros2'
    assert {c.topic for c in info.channels.values()} == TOPICS
    assert {s.encoding for s in info.schemas.values()} == {'ros2msg'}
    assert {c.message_encoding for c in info.channels.values()} == {'cdr'}
    counts = info.statistics.channel_message_counts
    assert all(counts.get(cid, 0) > 0 for cid in info.channels), counts
    assert [s.step for s in states] == list(range(ep['steps'] + 1))
    assert [s.episode for s in states] == [0] * len(states)
    assert states[-1].done and not any(s.done for s in states[:-1])
    assert [r.step for r in rewards] == list(range(1, ep['steps'] + 1))
    # the summary's numbers come from this recording: recompute two of them independently
    truth = scenario_from('').truth
    mae = [float(np.mean(np.abs(np.asarray(s.analysis.data, np.float64) - truth)))
           for s in states]
    np.testing.assert_allclose(mae, ep['mae_analysis_per_step_ppm'], rtol=1e-12)
    np.testing.assert_allclose([r.team_reward for r in rewards], ep['team_reward_per_step'],
                               rtol=1e-12)


def test_pictures_are_real_pictures(demo):
    import matplotlib.image
    out, _ = demo
    for name, min_w in (('maps.png', 1000), ('convergence.png', 700)):
        path = out / name
        assert path.stat().st_size > 30_000, name
        img = matplotlib.image.imread(path)
        h, w = img.shape[:2]
        assert w >= min_w and h >= 600, (name, img.shape)
        rgb = (img[..., :3] * 255).astype(np.uint8).reshape(-1, 3)
        colours = np.unique(rgb, axis=0)
        assert len(colours) > 200, (name, len(colours))      # not a blank or flat picture
        # neither mostly one colour: the commonest colour (the white page) under 90 %
        _, freq = np.unique(rgb, axis=0, return_counts=True)
        assert freq.max() / len(rgb) < 0.9, name


def test_a_replay_of_the_recording_writes_the_same_outputs(demo, tmp_path):
    out, _ = demo
    again = tmp_path / 'replay'
    run = subprocess.run([sys.executable, '-m', 'smog_bringup.replay', str(out / 'mission.mcap'),
                          '--out', str(again)], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    assert json.loads((again / 'summary.json').read_text()) == \
        json.loads((out / 'summary.json').read_text())
    outputs = ['analysis.tif', 'convergence.png', 'maps.png', 'summary.json', 'tracks.geojson',
               'variance.tif']
    assert sorted(p.name for p in again.iterdir()) == outputs
    for name in outputs:
        assert (again / name).read_bytes() == (out / name).read_bytes(), name
    assert run.stdout.splitlines()[-1] == next(
        line for line in demo[1].stdout.splitlines() if line.startswith('result:'))


def test_the_recording_verifies_against_its_keystore_and_no_other(demo, tmp_path):
    """Checked offline with the keystore's public keys: every message of the demo proves its
    sender; against another mission's keystore (a replay into another mission) none does."""
    from smog_common import keystore
    out, _ = demo
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['authentication'] == {'keystore': str(out / 'keystore'), 'checked': True,
                                         'unauthenticated': 0}
    other = str(tmp_path / 'other')
    keystore.create(other, 3)
    run = subprocess.run([sys.executable, '-m', 'smog_bringup.replay', str(out / 'mission.mcap'),
                          '--out', str(tmp_path / 'r'), '--keystore', other],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 1, run.stdout[-2000:] + run.stderr[-2000:]
    foreign = json.loads((tmp_path / 'r' / 'summary.json').read_text())
    assert foreign['episodes'] == [] and foreign['ignored']['unauthenticated'] > 50, foreign
    assert 'signed for mission' in run.stderr


def test_a_mission_that_cannot_finish_fails_clearly(tmp_path):
    # Real time: the first slot alone takes longer than the allowed 5 s.
    run = _demo(tmp_path / 'slow', '--time-scale', '1', '--timeout', '5', '--quiet',
                timeout=120)
    assert run.returncode == 1, run.stdout[-2000:] + run.stderr[-2000:]
    assert 'smog demo: error: the mission did not finish within 5 s' in run.stderr
    assert not (tmp_path / 'slow' / 'summary.json').exists()
    assert 'Traceback' not in run.stderr


def test_a_mission_that_stalls_is_stopped_and_says_where(tmp_path):
    # Real time: a slot takes 15 s or more (a flight and a 5 s hover), so no new global state
    # comes for 10 s (the nodes are up by then): the watchdog stops it long before --timeout.
    started = time.monotonic()
    run = _demo(tmp_path / 'stall', '--time-scale', '1', '--stall-s', '10', '--quiet',
                timeout=120)
    assert run.returncode == 1, run.stdout[-2000:] + run.stderr[-2000:]
    assert re.search(r'smog demo: error: the mission stalled (at episode 0 step \d+|before the '
                     r'first global state) for 10 s \(--stall-s', run.stderr), run.stderr[-2000:]
    assert time.monotonic() - started < 60
    assert not any(line.startswith('Traceback') for line in run.stderr.splitlines())


@pytest.mark.parametrize('checkpoint', ['missing', 'one_drone'])
def test_a_checkpoint_that_cannot_fly_the_mission_is_refused_at_once(tmp_path, checkpoint):
    """A missing file, or one drone's network for the 3-drone team: refused before any node
    starts, once, naming the file (not a WARN per state until the watchdog)."""
    path = tmp_path / f'{checkpoint}.pt'
    if checkpoint == 'one_drone':
        from smog_planner.learning.c51 import BatchedC51
        from smog_planner.observation import obs_dim
        BatchedC51(1, obs_dim(100, 1), 101, seed=0).save(str(path))
    started = time.monotonic()
    run = _demo(tmp_path / 'fatal', '--mode', 'greedy', '--checkpoint', str(path), '--quiet',
                timeout=120)
    assert run.returncode == 1, run.stdout[-2000:] + run.stderr[-2000:]
    assert re.search(r'smog demo: error: the mission failed: the launch refused it: .*'
                     + re.escape(str(path)), run.stderr), run.stderr[-2000:]
    if checkpoint == 'one_drone':
        assert f'checkpoint {path} holds a team of 1 drone(s) (100 cells); this mission ' \
               f'flies {N}' in run.stderr
    assert time.monotonic() - started < 60
    assert not (tmp_path / 'fatal' / 'summary.json').exists()
    assert 'Traceback' not in run.stderr


@pytest.mark.xdist_group('sitl')
def test_demo_on_sitl_writes_the_same_outputs_with_the_flown_paths(tmp_path):
    from sitl import find_binary, free_instances
    binary, why = find_binary()
    if binary is None:
        pytest.skip(f'no ArduPilot SITL: {why}')
    base = free_instances(N)
    if base != list(range(base[0], base[0] + N)):
        pytest.skip(f'no {N} consecutive free SITL instances: {base}')
    out = tmp_path / 'sitl'
    run = _demo(out, '--vehicle', 'sitl', '--sitl-binary', str(binary), '--sitl-instance-base',
                str(base[0]), '--budget', '300', '--mode', 'lawnmower', timeout=240)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    summary = json.load(open(out / 'summary.json'))
    (ep,) = summary['episodes']
    assert summary['mission']['vehicle'] == 'sitl' and summary['mission']['budget_m'] == [300.0]
    assert 0 < ep['mae_analysis_ppm'] < ep['mae_background_ppm'] and ep['lost'] == []
    for d in ep['distance_flown_m']:
        # Reported positions, not cell centres: the legs differ a little from 50 m multiples,
        # and the budget is charged with what was really flown.
        assert 0 < ep['budget_used_m'][d] <= 300.0
    from smog_bringup import report
    recording = report.collect(report.read_recording(out / 'mission.mcap').messages,
                               scenario_from('').grid)
    paths = recording.episodes[0].paths
    assert all(len(paths[f'drone_{i}']) > 5 for i in range(N)), {k: len(v) for k, v in
                                                                  paths.items()}
    assert (out / 'maps.png').stat().st_size > 10_000
