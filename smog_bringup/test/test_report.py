"""Tests of the demo's report (smog_bringup.report) on a small synthetic mission: a 3 x 2 map,
two drones, two slots; drone_0 is lost in slot 2 (silent: the state keeps it where it was),
drone_1 lands in slot 2. Table-driven over what a recording can hold besides that mission:
repeats, forged and malformed messages, NaN maps, out-of-order and missing slots. Then
`python -m smog_bringup.replay` (replay.write_recording_report, the demo's own report) on whole,
damaged and foreign recordings of it."""
import copy
import json
import math
import subprocess
import sys

import matplotlib.image
import numpy as np
import pytest
from geometry_msgs.msg import Point

from smog_bringup import plots, replay, report
from smog_common.grid import Grid
from smog_drone_sim.plume import Scenario, save_field
from smog_msgs.msg import (
    DroneStatus,
    EpisodeStart,
    GlobalState,
    Observation,
    PollutionMap,
    RewardSplit,
    Waypoint,
)

GRID = Grid(3, 2, 10.0)
IDS = ['drone_0', 'drone_1']
TRUTH = np.arange(1.0, 7.0)
X_B = TRUTH + 2.0                                            # MAE(x_b) = 2
X_A = [TRUTH + 1.0, TRUTH + 0.5, TRUTH + [0, 0, 0, 0, 0, 0.75]]    # MAE 1, 0.5, 0.125
# Per slot: cells, budgets, active. Slot 1: each flies 10 m; slot 2: drone_0 is lost where it
# was, drone_1 lands where it is.
SLOTS = [([0, 5], [100.0, 100.0], [True, True]), ([1, 4], [90.0, 90.0], [True, True]),
         ([1, 4], [90.0, 90.0], [False, False])]
PARAMS = {'scheme': 'difference', 'bias': 'over', 'alpha': 0.3, 'delta': 0.014, 'K': 1,
          'v0': 0.0, 'budgets': [100.0], 'n_drones': 2, 'max_missed': 3}
MISSION = {'mode': 'random', 'n_drones': 2, 'episodes': 1, 'seed': 4, 'vehicle': 'sim',
           'time_scale': 0.0, 'scenario': 'synthetic'}
FACTS = {'ros_domain_id': 42, 'runner_exit_status': 0}
NO_IGNORED = dict.fromkeys(report.IGNORED, 0)
NAN = float('nan')


def _map(values, grid=GRID):
    return PollutionMap(width=grid.width, height=grid.height, resolution=grid.resolution,
                        data=[float(v) for v in values])


def _at(cell):
    x, y = GRID.centre(cell)
    return Point(x=float(x), y=float(y), z=2.0)


def _state(e, t, analysis=None, ids=IDS):
    cells, budgets, active = SLOTS[t]
    return GlobalState(episode=e, step=t, drone_ids=ids, positions=[_at(c) for c in cells],
                       budgets=budgets, active=active,
                       analysis=_map(X_A[t] if analysis is None else analysis),
                       variance=_map([0, 0, 1, 1, 2, 2]), done=not any(active))


def _obs(e, d, t, cell, budget, landed=False, topic=None):
    return (topic or f'/{d}/observation', Observation(
        drone_id=d, episode=e, step=t, position=_at(min(cell, GRID.n - 1)), cell=cell,
        ppm=3.0, budget_remaining=budget, landed=landed))


def _with(m, **fields):
    for name, value in fields.items():
        setattr(m, name, value)
    return m


def _reward(e, t, team, split):
    return ('/smog/rewards', RewardSplit(episode=e, step=t, scheme='difference',
                                         team_reward=team, drone_ids=IDS, rewards=split))


def _start(e=0, cells=(0, 5)):
    return ('/smog/episode_start', EpisodeStart(episode=e, drone_ids=IDS,
                                                start_cells=list(cells), budgets=[100.0, 100.0]))


def _mission(e=0):
    """(topic, message) of one episode, in the order the nodes publish them."""
    wp = [(f'/{d}/waypoint', Waypoint(drone_id=d, episode=e, step=t, cell=c))
          for t, d, c in ((1, 'drone_0', 1), (1, 'drone_1', 4), (2, 'drone_0', 2),
                          (2, 'drone_1', 4))]
    return [
        ('/smog/background', _map(X_B)), _start(e),
        _obs(e, 'drone_0', 0, 0, 100.0), _obs(e, 'drone_1', 0, 5, 100.0),
        ('/smog/global_state', _state(e, 0)), wp[0], wp[1],
        _obs(e, 'drone_0', 1, 1, 90.0), _obs(e, 'drone_1', 1, 4, 90.0),
        ('/smog/global_state', _state(e, 1)), _reward(e, 1, 0.5, [0.3, 0.2]), wp[2], wp[3],
        _obs(e, 'drone_1', 2, 4, 90.0, landed=True),
        ('/smog/global_state', _state(e, 2)), _reward(e, 2, 0.25, [0.0, 0.25]),
    ]


def _summary(messages, mission=MISSION):
    recording = report.collect(messages, GRID, mission['episodes'],
                               report.slot_limit(PARAMS, GRID))
    return recording, report.summarize(recording, TRUTH, PARAMS, mission, FACTS)


def test_summary_numbers_of_a_small_mission():
    recording, summary = _summary(_mission())
    assert recording.notes == [] and summary['ignored'] == NO_IGNORED
    # summary.json's keys, in order: what `make demo` writes
    assert list(summary) == ['mission', 'episodes', 'missing_episodes', 'ignored']
    assert list(summary['mission']) == [
        'mode', 'n_drones', 'episodes', 'seed', 'vehicle', 'time_scale', 'scheme', 'bias', 'alpha',
        'delta_per_m', 'K', 'v0_ppm2', 'budget_m', 'scenario', 'grid', 'ros_domain_id',
        'runner_exit_status']
    assert summary['mission']['grid'] == {'width': 3, 'height': 2, 'resolution_m': 10.0}
    assert summary['missing_episodes'] == [] and report.problems(summary) == []
    (ep,) = summary['episodes']
    assert list(ep) == [
        'episode', 'complete', 'steps', 'seed', 'scheme', 'bias', 'alpha', 'delta_per_m',
        'mae_analysis_ppm', 'mae_background_ppm', 'mae_reduction', 'mean_variance_ppm2',
        'distance_flown_m', 'budget_used_m', 'rewards', 'team_reward_sum', 'reward_unit',
        'lost', 'start_cells', 'moves', 'cells_sensed', 'mae_analysis_per_step_ppm',
        'team_reward_per_step', 'missing']
    assert (ep['complete'], ep['missing']) == (True, [])
    assert (ep['steps'], ep['seed'], ep['scheme'], ep['reward_unit']) == (
        2, 4, 'difference', 'ppm')
    assert ep['mae_analysis_per_step_ppm'] == [1.0, 0.5, 0.125]
    assert (ep['mae_analysis_ppm'], ep['mae_background_ppm']) == (0.125, 2.0)
    assert ep['mae_reduction'] == pytest.approx(1 - 0.125 / 2)
    assert ep['mean_variance_ppm2'] == 1.0
    assert ep['distance_flown_m'] == {'drone_0': 10.0, 'drone_1': 10.0}
    assert ep['budget_used_m'] == {'drone_0': 10.0, 'drone_1': 10.0}
    assert ep['cells_sensed'] == {'drone_0': [0, 1], 'drone_1': [5, 4]}
    assert ep['moves'] == {'drone_0': 1, 'drone_1': 1}
    assert ep['lost'] == ['drone_0']          # inactive without a landing of its own
    assert ep['rewards'] == pytest.approx({'drone_0': 0.3, 'drone_1': 0.45})
    assert ep['team_reward_per_step'] == [0.5, 0.25] and ep['team_reward_sum'] == 0.75
    assert ep['start_cells'] == [0, 5]
    line = report.result_line(summary['episodes'])
    assert line.startswith('result: episode 0: 2 slots, MAE(x_a) 0.125 ppm vs MAE(x_b) 2 ppm')
    assert 'lost drone_0' in line and 'seed 4]' in line


def _before(*extra):
    """Messages first, then the mission: a first-copy-kept would take them."""
    return lambda ms: list(extra) + ms


def _after(*extra):
    return lambda ms: ms + list(extra)


def _drop(predicate):
    return lambda ms: [(t, m) for t, m in ms if not predicate(t, m)]


def _step(topic, step):
    return lambda t, m: t == topic and m.step == step


# name: (what the recording holds instead of the mission, ignored by kind, what the summary
# says otherwise than the clean one: {key of episode 0: value}).
CASES = {
    'every message twice (at-least-once resends)': (
        lambda ms: [x for pair in zip(ms, ms) for x in pair],
        {'duplicate': 7}, {}),
    'a waypoint and an observation for cell 5000': (
        _before(('/drone_0/waypoint', Waypoint(drone_id='drone_0', episode=0, step=1,
                                               cell=5000)),
                _obs(0, 'drone_0', 1, 5000, 90.0), _obs(0, 'drone_0', 2, 5000, 90.0, True)),
        {'malformed': 1}, {}),
    'a forged landing that disagrees with the state': (
        _after(_obs(0, 'drone_0', 2, 3, 90.0, landed=True)), {}, {}),
    'a forged landing on another drone\'s topic': (
        _after(_obs(0, 'drone_0', 2, 1, 90.0, landed=True, topic='/drone_1/observation')),
        {'malformed': 1}, {}),
    'NaN maps': (
        _before(('/smog/background', _map([NAN] * 6)),
                ('/smog/global_state', _state(0, 1, analysis=[NAN] * 6)),
                ('/smog/global_state', _state(0, 2, analysis=[1.0, math.inf, 0, 0, 0, 0]))),
        {'malformed': 3}, {}),
    'malformed assimilator messages': (
        _before(('/smog/global_state', GlobalState(episode=0, step=0, drone_ids=IDS)),
                ('/smog/global_state', Waypoint(drone_id='drone_0', episode=0, step=1)),
                _start(cells=(0, 999)),
                ('/smog/rewards', RewardSplit(episode=0, step=1, team_reward=9.0,
                                              drone_ids=IDS)),
                ('/smog/background', PollutionMap(width=3, height=2, data=[1.0])),
                ('/smog/background', _map([1.0] * 20, Grid(4, 5, 10.0)))),
        {'malformed': 6}, {}),
    'undecodable bytes': (_before(('/smog/global_state', None)), {'undecodable': 1}, {}),
    'out of order': (lambda ms: ms[:1] + ms[1:][::-1], {}, {}),
    'a conflicting copy after the genuine one': (
        _after(('/smog/global_state', _state(0, 1, analysis=TRUTH)), _reward(0, 2, 9.0, [9, 0]),
               _start(cells=(1, 2))),
        {'conflicting': 3}, {}),
    'another fleet in the episode': (
        _after(('/smog/global_state', _state(0, 1, ids=['drone_0', 'drone_9']))),
        {'conflicting': 1}, {}),
    'slots and episodes that are not the mission\'s': (
        _after(_reward(0, 40, 1.0, [0.5, 0.5]), ('/smog/global_state', _state(7, 0)),
               _start(e=3), ('/smog/global_state', _with(_state(0, 1), step=5)),
               ('/smog/global_state', _with(_state(0, 2), step=6))),
        {'orphan': 4, 'conflicting': 1}, {}),
    'a missing state': (
        _drop(_step('/smog/global_state', 1)), {},
        {'complete': False, 'missing': ['the global states of steps 1'],
         'mae_analysis_per_step_ppm': [1.0, None, 0.125],
         'cells_sensed': {'drone_0': [0], 'drone_1': [5]}, 'moves': {'drone_0': 0,
                                                                    'drone_1': 0}}),
    'a missing reward': (
        _drop(_step('/smog/rewards', 1)), {},
        {'complete': False, 'missing': ['the rewards of steps 1'],
         'team_reward_per_step': [None, 0.25], 'team_reward_sum': 0.25,
         'rewards': {'drone_0': 0.0, 'drone_1': 0.25}}),
    'no EpisodeStart: state 0 says where they started': (
        _drop(lambda t, m: t == '/smog/episode_start'), {},
        {'complete': False, 'missing': ['its EpisodeStart']}),
    'cut short before the final state': (
        _drop(lambda t, m: t in ('/smog/global_state', '/smog/rewards') and m.step == 2), {},
        {'complete': False, 'missing': ['its final (done) state'], 'steps': 1,
         'lost': [], 'mae_analysis_ppm': 0.5, 'mae_analysis_per_step_ppm': [1.0, 0.5],
         'team_reward_per_step': [0.5], 'team_reward_sum': 0.5,
         'rewards': {'drone_0': 0.3, 'drone_1': 0.2}, 'mean_variance_ppm2': 1.0,
         'mae_reduction': 0.75, 'budget_used_m': {'drone_0': 10.0, 'drone_1': 10.0}}),
    'no landing observation: both lost': (
        _drop(lambda t, m: t.endswith('observation') and m.landed), {},
        {'lost': ['drone_0', 'drone_1']}),
    'the final state says who is lost: it is believed over the landings': (
        lambda ms: [(t, _with(copy.deepcopy(m), lost=[False, True])
                     if t == '/smog/global_state' and m.step == 2 else m) for t, m in ms], {},
        {'lost': ['drone_1']}),
    'a message that proves no sender (keystore check) is left out, the rest stands': (
        lambda ms: ms[:3] + [('/smog/global_state', report.Unproven('unsigned'))] + ms[3:],
        {'unauthenticated': 1}, {}),
    'no background: no MAE(x_b)': (
        _drop(lambda t, m: t == '/smog/background'), {},
        {'mae_background_ppm': None, 'mae_reduction': None}),
}


@pytest.mark.parametrize('name', CASES)
def test_what_a_recording_holds_is_reported_or_counted(name, tmp_path):
    change, ignored, differs = CASES[name]
    _, clean = _summary(_mission())
    recording, summary = _summary(change(_mission()))
    assert summary['ignored'] == {**NO_IGNORED, **ignored}, recording.notes
    assert len(recording.notes) == sum(summary['ignored'].values())
    (ep,) = summary['episodes']
    assert {k: v for k, v in ep.items() if k in differs} == differs
    assert {k: v for k, v in ep.items() if k not in differs} == \
        {k: v for k, v in clean['episodes'][0].items() if k not in differs}
    assert report.problems(summary) == ([f"episode 0: the recording misses "
                                         f"{', '.join(differs['missing'])}"]
                                        if 'missing' in differs else [])
    assert report.result_line(summary['episodes']).startswith('result: episode 0')
    plots.draw(tmp_path / 'maps.png', tmp_path / 'convergence.png', recording, TRUTH, summary)


def test_what_is_left_out_says_why():
    recording, _ = _summary(CASES['malformed assimilator messages'][0](
        CASES['a waypoint and an observation for cell 5000'][0](_mission())))
    reasons = '\n'.join(recording.notes)
    for why in ('/drone_0/observation (episode 0, step 2): cell 5000 outside the 6-cell map '
                '(malformed)',
                '/smog/global_state (episode 0, step 0): drone_ids, positions, budgets and '
                'active differ in length',
                '/smog/global_state (episode 0, step 1): not a message of its topic type',
                '/smog/episode_start (episode 0): a start cell outside the 6-cell map',
                '/smog/rewards (episode 0, step 1): scheme',
                "/smog/background: its map is not the mission's 3 x 2 map"):
        assert why in reasons


def test_an_episode_not_recorded_is_listed():
    recording, summary = _summary(_mission(), {**MISSION, 'episodes': 2})
    assert summary['missing_episodes'] == [1]
    assert report.problems(summary) == ['the recording has no global state of episode 1']
    empty = report.summarize(report.collect([], GRID, 1), TRUTH, PARAMS, MISSION, FACTS)
    assert (empty['episodes'], empty['missing_episodes']) == ([], [0])
    assert report.result_line(empty['episodes']) == 'result: no episode was recorded'


# Odd values a message of each field type can carry (what a forger or a fault can send).
ODD = {'double': [NAN, math.inf, -1.0, 1e300], 'float': [NAN, -1.0], 'string': ['', 'drone_9'],
       'uint32': [0, 5000, 2 ** 32 - 1], 'boolean': [True, False]}


def _mutant(rng, m, depth=2):
    """A copy of m with one field (maybe of a nested message) set to an odd value."""
    m = copy.deepcopy(m)
    fields = m.get_fields_and_field_types()
    name = rng.choice(sorted(fields))
    kind, value = fields[name], getattr(m, name)
    if kind.startswith('sequence<'):
        element = kind[len('sequence<'):-1]
        odd = ODD.get(element, [None])
        choice = rng.integers(4)
        items = list(value)
        if choice == 0:
            items = []
        elif choice == 1:
            items = items[:-1]
        elif odd[0] is not None:
            k = rng.integers(len(odd))
            items = items + [odd[k]] if choice == 2 else [odd[k]] * len(items)
        setattr(m, name, items)
    elif kind in ODD:
        setattr(m, name, ODD[kind][rng.integers(len(ODD[kind]))])
    elif depth and hasattr(value, 'get_fields_and_field_types'):
        setattr(m, name, _mutant(rng, value, depth - 1))
    return m


def _mutants(rng, messages, n):
    """n recordings of the mission with some messages' fields set to odd values, some out
    of order."""
    for _ in range(n):
        out = [(t, _mutant(rng, m) if rng.random() < 0.3 else m) for t, m in messages]
        yield [out[i] for i in rng.permutation(len(out))] if rng.random() < 0.3 else out


def test_no_recording_makes_the_report_fail(tmp_path):
    rng = np.random.default_rng(0)
    for k, messages in enumerate(_mutants(rng, _mission() + _mission(1)[1:], 60)):
        recording, summary = _summary(messages, {**MISSION, 'episodes': 2})
        assert sum(summary['ignored'].values()) == len(recording.notes)
        report.problems(summary)
        report.result_line(summary['episodes'])
        if summary['episodes'] and k % 10 == 0:
            plots.draw(tmp_path / 'maps.png', tmp_path / 'conv.png', recording, TRUTH, summary)


def test_pictures_are_written(tmp_path):
    for episodes in (1, 2):   # one episode: bars of the team reward; more: a line each
        mission = {**MISSION, 'episodes': episodes}
        recording, summary = _summary(_mission(0) + _mission(1)[1:], mission)
        maps, convergence = tmp_path / f'maps{episodes}.png', tmp_path / f'conv{episodes}.png'
        plots.draw(maps, convergence, recording, TRUTH, summary)
        for path in (maps, convergence):
            image = matplotlib.image.imread(path)
            assert image.shape[0] >= 600 and image.shape[1] >= 700, path
            assert len(np.unique(image.reshape(-1, image.shape[-1]), axis=0)) > 50, path


def _write(path, messages, first=(), last=()):
    """An MCAP recording of messages, with metadata records (name, {key: value}) first and
    last."""
    from smog_bringup.recorder import McapRecorder
    with McapRecorder(path, chunk_size=1024) as rec:
        for name, data in first:
            rec.add_metadata(name, data)
        for i, (topic, msg) in enumerate(messages):
            rec.write(topic, msg, (i + 1) * 1_000_000)
        for name, data in last:
            rec.add_metadata(name, data)
    return path


def test_a_recording_is_read_back_without_rclpy(tmp_path):
    path = _write(tmp_path / 'mission.mcap', _mission() + [('/diagnostics', _diagnostics())],
                  [('smog_mission', {'json': '{}'})])
    _, expected = _summary(_mission())
    contents = report.read_recording(path)
    assert (contents.read, contents.damage, contents.metadata) == (
        len(_mission()) + 1, None, {'smog_mission': {'json': '{}'}})
    assert report.summarize(report.collect(contents.messages, GRID, 1), TRUTH, PARAMS, MISSION,
                            FACTS) == expected
    probe = ('import sys; from smog_bringup import report; '
             f"t = report.read_recording({str(path)!r}); "
             "print(t.read, 'rclpy' in sys.modules)")
    out = subprocess.run([sys.executable, '-c', probe], capture_output=True, text=True,
                         check=True).stdout
    assert out.split() == [str(len(_mission()) + 1), 'False']


@pytest.mark.parametrize('damage, read, why', [
    (lambda b: b[:len(b) // 2], (1, 128), 'EndOfFile'),
    (lambda b: b[:len(b) - 100], (128, 129), 'unpack'),    # the summary section cut
    (lambda b: b[:len(b) // 2] + bytes([b[len(b) // 2] ^ 0xff]) + b[len(b) // 2 + 1:],
     (1, 128), 'CRCValidationError'),
    (lambda b: b'not an mcap file at all', (0, 1), 'InvalidMagic'),
    (lambda b: b'', (0, 1), 'EndOfFile'),
])
def test_a_damaged_recording_is_read_as_far_as_it_goes(tmp_path, damage, read, why):
    messages = [m for _ in range(8) for m in _mission()]     # 128 messages, several chunks
    data = _write(tmp_path / 'whole.mcap', messages).read_bytes()
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(damage(data))
    contents = report.read_recording(cut)
    assert read[0] <= contents.read < read[1] and len(contents.messages) <= contents.read
    assert contents.damage.startswith(f'the file is damaged after {contents.read} message(s)')
    assert why in contents.damage


def _diagnostics():
    from diagnostic_msgs.msg import DiagnosticArray
    return DiagnosticArray()


def test_flown_paths_come_from_the_status_positions_of_each_episode(tmp_path):
    def status(d, x, y):
        return (f'/{d}/status', DroneStatus(drone_id=d, position=Point(x=x, y=y, z=10.0)))
    messages = _mission()
    before = [status('drone_0', 1.0, 1.0)]              # before any episode: no episode's path
    flown = [status('drone_0', 5.0, 5.0), status('drone_0', 9.0, 6.0),
             status('drone_1', float('nan'), 0.0),      # not a position
             status('drone_1', 500.0, 5.0),             # off the map
             ('/drone_1/status', DroneStatus(drone_id='drone_0')),  # on another's topic
             status('drone_1', 25.0, 15.0)]
    recording, summary = _summary(messages[:1] + before + messages[1:5] + flown + messages[5:])
    assert recording.episodes[0].paths == {'drone_0': [(5.0, 5.0), (9.0, 6.0)],
                                           'drone_1': [(25.0, 15.0)]}
    assert summary['ignored'] == {**NO_IGNORED, 'malformed': 1}     # the one on another's
    maps = tmp_path / 'maps.png'
    plots.draw(maps, tmp_path / 'convergence.png', recording, TRUTH, summary)
    assert matplotlib.image.imread(maps).shape[0] > 100


# ------------------------------------------------------------------------------ replay

RUN_FACTS = {'ros_domain_id': 42, 'runner_exit_status': 0, 'wall_s': 1.5}


@pytest.fixture
def recorded(tmp_path):
    """A recording of two episodes, as the demo writes it: MISSION first, RUN last."""
    field = save_field(tmp_path / 'field.npz', Scenario(GRID, TRUTH, 'synthetic'))
    params = {**PARAMS, 'scenario': str(field), 'seed': 4}
    mission = {k: v for k, v in MISSION.items() if k != 'scenario'} | {'episodes': 2}

    def write(name='mission.mcap'):
        messages = _mission(0) + _mission(1)[1:]
        return _write(tmp_path / name, messages,
                      [(replay.MISSION, replay.mission_record(mission, params))],
                      [(replay.RUN, replay.run_record(RUN_FACTS))])
    return write


def _replay(capsys, *argv):
    status = replay.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return status, out, err


def test_a_replay_writes_what_the_demo_wrote(recorded, tmp_path, capsys):
    path = recorded()
    status, out, err = _replay(capsys, path, '--out', tmp_path / 'a')
    # Unsigned and with no keystore named: reported, and said to be unchecked.
    assert status == 0 and err == ('smog replay: warning: signatures not checked: no keystore '
                                   '(give --keystore DIR)\n'), err
    summary = json.loads((tmp_path / 'a' / 'summary.json').read_text())
    assert summary['authentication'] == {'keystore': None, 'checked': False,
                                         'unauthenticated': 0}
    assert summary['mission']['scenario'] == 'synthetic' and summary['mission']['episodes'] == 2
    assert summary['mission']['wall_s'] == 1.5            # the run's facts, from RUN
    assert summary['recording'] == {'messages_read': 31, 'damage': None}
    assert summary['files'] == {'recording': 'mission.mcap', 'summary': 'summary.json',
                                'maps': 'maps.png', 'convergence': 'convergence.png'}
    assert [e['lost'] for e in summary['episodes']] == [['drone_0'], ['drone_0']]
    assert 'smog replay: 31 messages read' in out and out.splitlines()[-1].startswith(
        'result: episode 0: 2 slots')
    # The same recording, the same outputs, byte for byte.
    assert _replay(capsys, path, '--out', tmp_path / 'b')[0] == 0
    for name in ('summary.json', 'maps.png', 'convergence.png'):
        assert (tmp_path / 'a' / name).read_bytes() == (tmp_path / 'b' / name).read_bytes()


def test_a_damaged_recording_is_reported_as_far_as_it_goes(recorded, tmp_path, capsys):
    whole = recorded().read_bytes()
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(whole[:len(whole) // 2])
    status, out, err = _replay(capsys, cut, '--out', tmp_path / 'cut')
    assert status == 1
    summary = json.loads((tmp_path / 'cut' / 'summary.json').read_text())
    read = summary['recording']['messages_read']
    assert 0 < read < 31
    assert summary['recording']['damage'].startswith(f'the file is damaged after {read} '
                                                     'message(s)')
    assert f'reporting the {read} message' in err
    assert 'no smog_run metadata record' in err                     # written last: cut off
    assert summary['mission']['episodes'] == 2 and 'wall_s' not in summary['mission']
    assert (tmp_path / 'cut' / 'maps.png').exists()
    assert not all(e['complete'] for e in summary['episodes']) or summary['missing_episodes']
    assert 'Traceback' not in err


@pytest.mark.parametrize('content, why', [
    (b'', 'holds no readable message'),
    (b'this is not an MCAP file, just some text', 'InvalidMagic'),
])
def test_what_is_not_a_recording_is_an_error(tmp_path, capsys, content, why):
    path = tmp_path / 'x.mcap'
    path.write_bytes(content)
    status, out, err = _replay(capsys, path, '--out', tmp_path / 'out')
    assert status == 1 and why in err and err.startswith('smog replay: error:')
    assert not (tmp_path / 'out' / 'summary.json').exists()


def test_a_missing_recording_is_a_usage_error(tmp_path, capsys):
    with pytest.raises(SystemExit) as info:
        replay.main([str(tmp_path / 'nope.mcap')])
    assert info.value.code == 2
    assert "no recording '" in capsys.readouterr().err


def test_a_foreign_recording_is_reported_with_the_launch_defaults(tmp_path, capsys):
    # No metadata: the launch file's defaults, whose map (10 x 10) is not this mission's: its
    # messages are refused, counted, and the replay says it has nothing to report.
    path = _write(tmp_path / 'foreign.mcap', _mission())
    status, out, err = _replay(capsys, path, '--out', tmp_path / 'out')
    assert status == 1
    assert 'no whole smog_mission metadata record' in err
    assert 'the recording has no global state' in err
    summary = json.loads((tmp_path / 'out' / 'summary.json').read_text())
    assert summary['episodes'] == [] and summary['ignored']['malformed'] == 4
    assert summary['files'] == {'recording': 'foreign.mcap', 'summary': 'summary.json'}
    assert out.splitlines()[-1] == 'result: no episode was recorded'
