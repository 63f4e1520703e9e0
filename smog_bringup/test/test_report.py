"""Tests of the demo's report (smog_bringup.report) on a small synthetic mission: a 3 x 2 map,
two drones, two slots; drone_0 is lost after slot 1, drone_1 lands in slot 2."""
import subprocess
import sys

import matplotlib.image
import numpy as np
import pytest
from geometry_msgs.msg import Point

from smog_bringup import plots, report
from smog_common.grid import Grid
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
PARAMS = {'scheme': 'difference', 'bias': 'over', 'alpha': 0.3, 'delta': 0.014, 'K': 1,
          'v0': 0.0, 'budgets': [100.0]}
MISSION = {'mode': 'random', 'n_drones': 2, 'episodes': 1, 'seed': 4, 'vehicle': 'sim',
           'time_scale': 0.0, 'scenario': 'synthetic'}
FACTS = {'ros_domain_id': 42, 'runner_exit_status': 0}


def _map(values):
    return PollutionMap(width=GRID.width, height=GRID.height, resolution=GRID.resolution,
                        data=[float(v) for v in values])


def _at(cell):
    x, y = GRID.centre(cell)
    return Point(x=float(x), y=float(y), z=2.0)


def _state(e, t, active):
    return GlobalState(episode=e, step=t, drone_ids=IDS, positions=[_at(0), _at(5)],
                       budgets=[100.0, 100.0], active=active, analysis=_map(X_A[t]),
                       variance=_map([0, 0, 1, 1, 2, 2]), done=not any(active))


def _obs(e, d, t, cell, budget, landed=False):
    return (f'/{d}/observation', Observation(drone_id=d, episode=e, step=t, position=_at(cell),
                                             cell=cell, ppm=3.0, budget_remaining=budget,
                                             landed=landed))


def _mission(e=0):
    """(topic, message) of one episode, in the order the nodes publish them."""
    wp = [(f'/{d}/waypoint', Waypoint(drone_id=d, episode=e, step=t, cell=c))
          for t, d, c in ((1, 'drone_0', 1), (1, 'drone_1', 4), (2, 'drone_0', 2),
                          (2, 'drone_1', 4))]
    return [
        ('/smog/background', _map(X_B)),
        ('/smog/episode_start', EpisodeStart(episode=e, drone_ids=IDS, start_cells=[0, 5],
                                             budgets=[100.0, 100.0])),
        _obs(e, 'drone_0', 0, 0, 100.0), _obs(e, 'drone_1', 0, 5, 100.0),
        ('/smog/global_state', _state(e, 0, [True, True])), wp[0], wp[1],
        _obs(e, 'drone_0', 1, 1, 90.0), _obs(e, 'drone_1', 1, 4, 90.0),
        ('/smog/global_state', _state(e, 1, [True, True])),
        ('/smog/rewards', RewardSplit(episode=e, step=1, scheme='difference', team_reward=0.5,
                                      drone_ids=IDS, rewards=[0.3, 0.2])), wp[2], wp[3],
        _obs(e, 'drone_1', 2, 4, 90.0, landed=True),
        ('/smog/global_state', _state(e, 2, [False, False])),
        ('/smog/rewards', RewardSplit(episode=e, step=2, scheme='difference', team_reward=0.25,
                                      drone_ids=IDS, rewards=[0.0, 0.25])),
    ]


def _summary(messages, mission=MISSION):
    recording = report.collect(messages)
    report.check_complete(recording, mission['episodes'], GRID)
    return recording, report.summarize(recording, TRUTH, PARAMS, mission, FACTS)


def test_summary_numbers_of_a_small_mission():
    recording, summary = _summary(_mission())
    assert recording.skipped == []
    # summary.json's keys, in order: what `make demo` writes
    assert list(summary) == ['mission', 'episodes']
    assert list(summary['mission']) == [
        'mode', 'n_drones', 'episodes', 'seed', 'vehicle', 'time_scale', 'scheme', 'bias', 'alpha',
        'delta_per_m', 'K', 'v0_ppm2', 'budget_m', 'scenario', 'grid', 'ros_domain_id',
        'runner_exit_status']
    assert summary['mission']['grid'] == {'width': 3, 'height': 2, 'resolution_m': 10.0}
    (ep,) = summary['episodes']
    assert list(ep) == [
        'episode', 'steps', 'seed', 'scheme', 'bias', 'alpha', 'delta_per_m',
        'mae_analysis_ppm', 'mae_background_ppm', 'mae_reduction', 'mean_variance_ppm2',
        'distance_flown_m', 'budget_used_m', 'rewards', 'team_reward_sum', 'reward_unit',
        'lost', 'start_cells', 'moves', 'cells_sensed', 'mae_analysis_per_step_ppm',
        'team_reward_per_step']
    assert (ep['steps'], ep['seed'], ep['scheme'], ep['reward_unit']) == (
        2, 4, 'difference', 'ppm')
    assert ep['mae_analysis_per_step_ppm'] == [1.0, 0.5, 0.125]
    assert (ep['mae_analysis_ppm'], ep['mae_background_ppm']) == (0.125, 2.0)
    assert ep['mae_reduction'] == pytest.approx(1 - 0.125 / 2)
    assert ep['mean_variance_ppm2'] == 1.0
    assert ep['distance_flown_m'] == {'drone_0': 10.0, 'drone_1': 10.0}
    assert ep['budget_used_m'] == {'drone_0': 10.0, 'drone_1': 10.0}
    assert ep['cells_sensed'] == {'drone_0': [0, 1], 'drone_1': [5, 4, 4]}
    assert ep['moves'] == {'drone_0': 1, 'drone_1': 1}
    assert ep['lost'] == ['drone_0']          # inactive without having landed
    assert ep['rewards'] == pytest.approx({'drone_0': 0.3, 'drone_1': 0.45})
    assert ep['team_reward_per_step'] == [0.5, 0.25] and ep['team_reward_sum'] == 0.75
    assert ep['start_cells'] == [0, 5]
    line = report.result_line(summary['episodes'])
    assert line.startswith('result: episode 0: 2 slots, MAE(x_a) 0.125 ppm vs MAE(x_b) 2 ppm')
    assert 'lost drone_0' in line and 'seed 4]' in line


def test_bad_recorded_traffic_is_left_out_and_listed(tmp_path):
    _, clean = _summary(_mission())
    bad = [   # each comes before the genuine messages, so a first-copy-kept would take it
        ('/drone_0/waypoint', Waypoint(drone_id='drone_0', episode=0, step=1, cell=5000)),
        ('/drone_1/waypoint', Waypoint(drone_id='drone_0', episode=0, step=2, cell=1)),
        ('/drone_0/observation', Observation(drone_id='drone_9', episode=0, step=0)),
        ('/drone_0/observation', Observation(drone_id='drone_0', episode=0, step=0,
                                             cell=5000)),
        ('/drone_1/observation', Observation(drone_id='drone_1', episode=0, step=1, cell=3,
                                             ppm=-7.0, budget_remaining=1.0)),
        _obs(0, 'drone_1', 40, 3, 50.0),
        ('/smog/global_state', GlobalState(episode=0, step=0, drone_ids=IDS,
                                           analysis=PollutionMap(width=3, height=2,
                                                                 data=[1.0, 2.0]))),
        ('/smog/episode_start', EpisodeStart(episode=0, drone_ids=IDS, start_cells=[0, 999],
                                             budgets=[1.0, 1.0])),
        ('/smog/rewards', RewardSplit(episode=0, step=1, team_reward=9.0, drone_ids=IDS)),
        ('/smog/background', PollutionMap(width=3, height=2, data=[1.0])),
    ]
    recording, summary = _summary(bad + _mission())
    assert summary == clean
    reasons = '\n'.join(recording.skipped)
    assert len(recording.skipped) == len(bad), reasons
    for why in ('/drone_0/waypoint (episode 0, step 1): cell 5000 outside the 6-cell map',
                "/drone_1/waypoint (episode 0, step 2): 'drone_0''s message on drone_1's topic",
                "'drone_9''s message on drone_0's topic", 'cell 5000 outside',
                'reading -7.0 ppm is not a concentration',
                'drone_1/observation (episode 0, step 40): the episode has no global state',
                '/smog/global_state (episode 0, step 0): drone_ids, positions',
                '/smog/episode_start (episode 0): a start cell outside',
                '/smog/rewards (episode 0, step 1): drone_ids and rewards differ',
                '/smog/background: its data is not width x height values'):
        assert why in reasons
    plots.draw(tmp_path / 'maps.png', tmp_path / 'convergence.png', recording, TRUTH,
                summary)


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


@pytest.mark.parametrize('drop, message', [
    (lambda t, m: t == '/smog/background', 'no background map'),
    (lambda t, m: t == '/smog/rewards' and m.step == 2, 'misses the rewards of slots [2]'),
    (lambda t, m: t == '/smog/global_state' and m.step == 1, 'misses global states [1]'),
    (lambda t, m: t == '/smog/episode_start', 'misses its EpisodeStart'),
    (lambda t, m: t == '/drone_1/waypoint' and m.step == 2, "drone_1's waypoints of slots [2]"),
    (lambda t, m: t == '/drone_0/observation' and m.step == 1,
     "drone_0's observations of slots [1]"),
])
def test_an_incomplete_recording_is_an_error(drop, message):
    with pytest.raises(report.RecordingError, match=message.replace('[', r'\[')):
        _summary([(t, m) for t, m in _mission() if not drop(t, m)])


def test_the_map_must_be_the_scenarios():
    recording = report.collect(_mission())
    with pytest.raises(report.RecordingError, match='the mission map is 3 x 2, the scenario '
                                                    'is 10 x 10'):
        report.check_complete(recording, 1, Grid())
    with pytest.raises(report.RecordingError, match='no messages of episode 1'):
        report.check_complete(recording, 2, GRID)


def test_a_recording_is_read_back_without_rclpy(tmp_path):
    from smog_bringup.recorder import McapRecorder
    path = tmp_path / 'mission.mcap'
    with McapRecorder(path) as rec:
        for i, (topic, msg) in enumerate(_mission() + [('/diagnostics', _diagnostics())]):
            rec.write(topic, msg, (i + 1) * 1_000_000)
    _, expected = _summary(_mission())
    recording = report.read_recording(path)
    report.check_complete(recording, 1, GRID)
    assert report.summarize(recording, TRUTH, PARAMS, MISSION, FACTS) == expected
    probe = ('import sys; from smog_bringup import report; '
             f"r = report.read_recording({str(path)!r}); "
             "print(sorted(r.episodes), 'rclpy' in sys.modules)")
    out = subprocess.run([sys.executable, '-c', probe], capture_output=True, text=True,
                         check=True).stdout
    assert out.split() == ['[0]', 'False']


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
    recording = report.collect(messages[:1] + before + messages[1:5] + flown + messages[5:])
    assert recording.episodes[0].paths == {'drone_0': [(5.0, 5.0), (9.0, 6.0)],
                                           'drone_1': [(25.0, 15.0)]}
    report.check_complete(recording, 1, GRID)
    summary = report.summarize(recording, TRUTH, PARAMS, MISSION, FACTS)
    maps = tmp_path / 'maps.png'
    plots.draw(maps, tmp_path / 'convergence.png', recording, TRUTH, summary)
    assert matplotlib.image.imread(maps).shape[0] > 100
