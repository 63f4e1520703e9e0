"""The mission's grid as launch arguments: given to every node that builds a scenario (and to
the policies, which check a checkpoint against it), and a bad one refused before any node
starts, once for all the nodes it concerns."""
import pathlib

import pytest

from smog_bringup import launch_main, preflight
from smog_bringup.launcher import LaunchDescription

MISSION = str(pathlib.Path(__file__).resolve().parents[1] / 'launch' / 'mission.launch.yaml')
GRID = ['grid_width:=20', 'grid_height:=15', 'resolution:=30']


def _specs(tmp_path, *args):
    return LaunchDescription.from_file(MISSION, ['security:=false', *args],
                                       params_dir=str(tmp_path))


def test_every_node_that_needs_the_grid_gets_it(tmp_path):
    grid = {'grid_width': 20, 'grid_height': 15, 'resolution': 30.0}
    for vehicle in ('sim', 'sitl'):
        specs = _specs(tmp_path, 'n_drones:=2', f'vehicle:={vehicle}', *GRID)
        nodes = [s for s in specs if s.node_name and 'views' not in s.node_name]
        assert len(nodes) == 5, [s.name for s in specs]
        for s in nodes:
            params = preflight.node_parameters(s.cmd, s.node_name)
            assert {k: params[k] for k in grid} == grid, s.name
            assert isinstance(params['resolution'], float)
        sitl = [s for s in specs if s.name.startswith('drone_1_sitl')]
        if vehicle == 'sitl':   # its home cell is on the same grid
            cmd = ' '.join(sitl[0].cmd)
            assert '--grid-width 20 --grid-height 15 --resolution 30' in cmd, cmd
    assert preflight.problems(specs) == []


@pytest.mark.parametrize('args,why', [
    (['grid_width:=0'], 'grid_width must be a whole number of cells >= 1, got 0'),
    (['grid_height:=-2'], 'grid_height must be a whole number of cells >= 1, got -2'),
    (['resolution:=0'], 'resolution must be > 0, got 0.0'),
    (['grid_width:=2', 'grid_height:=1'], "n_drones (3) must not exceed the grid's 2 cells")])
def test_a_bad_grid_is_one_line_before_any_node_starts(tmp_path, args, why):
    found = preflight.problems(_specs(tmp_path, *args))
    assert len(found) == 1 and found[0].startswith(why), found


def test_the_launcher_refuses_a_bad_grid_at_start(capsys):
    assert launch_main.main(['security:=false', 'grid_width:=0']) == 2
    err = capsys.readouterr().err
    assert err.count('launch: error: grid_width must be a whole number of cells >= 1') == 1
    assert '[INFO]' not in err


def test_a_fixed_action_checkpoint_for_another_grid_is_refused_naming_file_and_grids(tmp_path):
    from smog_planner.experiments.config import SHIPPED
    from smog_planner.learning.c51 import BatchedC51
    from smog_planner.observation import obs_dim
    path = str(tmp_path / 'paper.pt')
    BatchedC51(3, obs_dim(100, 3), 101, seed=0).save(path)
    found = preflight.problems(_specs(tmp_path, 'mode:=greedy', f'checkpoint:={path}', *GRID))
    assert found == [f'{path}: a fixed-action C51 network (an output per cell) for a grid of '
                     "100 cells cannot fly this mission's grid of 20 x 15 cells of 30 m: train "
                     'one on this grid, or fly a per-action-feature learner (train preset '
                     'cells) (drone_0_policy-4, drone_1_policy-6, drone_2_policy-8)']
    assert preflight.problems(_specs(tmp_path, 'mode:=greedy', f'checkpoint:={path}')) == []
    # the per-action-feature learner flies any grid
    assert preflight.problems(_specs(tmp_path, 'mode:=greedy', f'checkpoint:={SHIPPED}',
                                     *GRID)) == []
