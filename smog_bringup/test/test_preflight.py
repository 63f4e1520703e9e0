"""The mission checked before any node starts (preflight.py): each problem once, naming the
nodes; the checkpoint against the fleet; the parameters typed as the nodes take them."""
import pathlib

import pytest

from smog_bringup import launch_main, preflight
from smog_bringup.launcher import LaunchDescription

MISSION = str(pathlib.Path(__file__).resolve().parents[1] / 'launch' / 'mission.launch.yaml')


def problems(tmp_path, *args):
    return preflight.problems(LaunchDescription.from_file(
        MISSION, ['security:=false', *args], params_dir=str(tmp_path)))


def test_the_default_mission_has_no_problem(tmp_path):
    assert problems(tmp_path) == []
    assert problems(tmp_path, 'n_drones:=8', 'vehicle:=sitl', 'mode:=train') == []


def test_a_bad_value_is_said_once_for_every_node_it_concerns(tmp_path):
    found = problems(tmp_path, 'n_drones:=2', 'time_scale:=-1.0', 'alpha:=2.0', 'mode:=foo')
    assert found == [
        'alpha must be in (0, 1], got 2.0 (background-error std sigma = alpha x_b; the paper '
        'studies 0.1-0.7) (assimilator-1)',
        'time_scale must be >= 0, got -1.0 (drone_0_sim-3, drone_1_sim-5)',
        "mode 'foo' is no mode: use one of random, lawnmower, greedy_variance, "
        'greedy_variance_per_m, rollout_variance, greedy, train (drone_0_policy-4, '
        'drone_1_policy-6)']


@pytest.mark.parametrize('arg,why', [('delta:=0.0', 'delta must be > 0'),
                                     ('budget:=-5.0', 'budgets must be finite and > 0'),
                                     ('silence_s:=0.0', 'silence_s must be > 0'),
                                     ('mode:=greedy', 'needs checkpoint')])
def test_out_of_range_mission_parameters(tmp_path, arg, why):
    assert any(why in line for line in problems(tmp_path, arg)), problems(tmp_path, arg)


def test_a_checkpoint_for_another_fleet_is_refused_naming_the_file(tmp_path):
    from smog_planner.learning.c51 import BatchedC51
    from smog_planner.observation import obs_dim
    path = str(tmp_path / 'one_drone.pt')
    BatchedC51(1, obs_dim(100, 1), 101, seed=0).save(path)
    found = problems(tmp_path, 'n_drones:=3', 'mode:=greedy', f'checkpoint:={path}')
    assert found == [f'checkpoint {path} holds a team of 1 drone(s) (100 cells); this mission '
                     'flies 3 (drone_0_policy-4, drone_1_policy-6, drone_2_policy-8)']
    assert problems(tmp_path, 'n_drones:=1', 'mode:=greedy', f'checkpoint:={path}') == []
    missing = problems(tmp_path, 'mode:=greedy', f'checkpoint:={tmp_path}/none.pt')
    assert len(missing) == 1 and 'none.pt' in missing[0]


def test_the_launch_refuses_before_starting_any_node(capsys):
    assert launch_main.main(['security:=false', 'time_scale:=-1']) == 2
    err = capsys.readouterr().err
    assert err.count('time_scale must be >= 0') == 1 and '[INFO]' not in err


def test_a_keystore_problem_is_one_line_for_every_node(tmp_path):
    found = preflight.problems(LaunchDescription.from_file(
        MISSION, ['n_drones:=2', f'keystore:={tmp_path}/no_keys'], params_dir=str(tmp_path)))
    assert len(found) == 1 and f'{tmp_path}/no_keys' in found[0], found
    assert found[0].endswith('(assimilator-1, views-2, drone_0_sim-3, drone_0_policy-4, '
                             'drone_1_sim-5, drone_1_policy-6)'), found
    from smog_common import keystore
    keystore.create(str(tmp_path / 'keys'), 2)
    assert preflight.problems(LaunchDescription.from_file(
        MISSION, ['n_drones:=2', f'keystore:={tmp_path}/keys'], params_dir=str(tmp_path))) == []


def test_a_fleet_of_any_size_is_composed_and_checked_like_its_processes(tmp_path):
    assert problems(tmp_path, 'n_drones:=12') == []
    assert problems(tmp_path, 'n_drones:=2', 'fleet:=composed') == []
    found = problems(tmp_path, 'n_drones:=12', 'fleet:=composed', 'time_scale:=-1.0',
                     'mode:=foo')
    # One line each, naming the fleet process once (it hosts all 24 nodes).
    assert [line.rsplit(' (', 1)[1] for line in found] == ['fleet-3)', 'fleet-3)'], found
    assert found[0].startswith('time_scale must be >= 0') and "mode 'foo'" in found[1]


@pytest.mark.parametrize('args,started', [(('n_drones:=12', 'fleet:=processes'), 8),
                                          (('n_drones:=12', 'vehicle:=sitl'), 0)])
def test_a_fleet_the_launch_cannot_start_is_refused_with_the_reason(tmp_path, args, started):
    (line,) = {line.rsplit(' (', 1)[0] for line in problems(tmp_path, *args)}
    assert line.startswith(f'n_drones 12, but the launch starts {started} drone(s)'), line


def test_a_fleet_the_machine_cannot_host_is_refused_with_the_reason(tmp_path, monkeypatch):
    monkeypatch.setattr(preflight, 'memory_available_mb', lambda: 500.0)
    assert problems(tmp_path, 'n_drones:=3') == []   # 7 processes, ~420 MB
    (line,) = problems(tmp_path, 'n_drones:=8', 'fleet:=processes')
    assert line.startswith('the mission needs about 1080 MB (18 processes, 8 drones), more '
                           'than the 500 MB'), line
    assert problems(tmp_path, 'n_drones:=8', 'fleet:=composed') == []
