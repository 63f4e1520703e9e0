"""Missions on other grids than the paper's 10 x 10: the env, the experiments, and the learned
planners (a fixed-action network refuses another grid at start; the per-action-feature one
flies any)."""
import numpy as np
import pytest

from smog_common.grid import Grid
from smog_common.mission import MissionConfig
from smog_drone_sim.plume import fft07_surrogate
from smog_planner.env import SmogParallelEnv
from smog_planner.experiments import config as experiments_config
from smog_planner.experiments import run as experiments
from smog_planner.experiments.config import Setting
from smog_planner.learning.c51 import BatchedC51, CheckpointError
from smog_planner.learning.train import train
from smog_planner.learning.train_config import preset
from smog_planner.observation import obs_dim
from smog_planner.params import PolicyParams
from smog_planner.planners.policies import LearnedPolicy, make_policy, run_episode

SHIPPED = experiments_config.SHIPPED   # DA-IQL-Cells, trained on the 10 x 10 grid
OTHER = dict(grid_width=20, grid_height=15, resolution=30.0)


def test_the_env_runs_an_episode_on_a_50_by_50_grid():
    env = SmogParallelEnv(n_drones=3, budgets=600.0, grid_width=50, grid_height=50)
    assert env.grid == Grid(50, 50, 50.0) and env.n_actions == 2501
    assert env.observation_space('drone_0')['action_mask'].shape == (2501,)
    m = run_episode(env, make_policy('greedy_variance_per_m', alpha=0.3, delta=0.014), seed=1)
    assert not env.agents and m['steps'] > 3 and m['illegal_actions'] == 0
    assert m['mae_analysis'] < m['mae_background']
    assert max(m['distance_per_drone']) <= 600.0 + 1e-9


def test_the_env_refuses_a_scenario_on_another_grid():
    with pytest.raises(ValueError, match="the mission's is 20 x 15 cells of 30 m"):
        SmogParallelEnv(scenario=fft07_surrogate(), **OTHER)
    env = SmogParallelEnv(**OTHER)
    assert env.scenario.grid == Grid(20, 15, 30.0)
    with pytest.raises(ValueError, match="env's grid"):
        env.reset(seed=0, options={'scenario': fft07_surrogate()})


def _fixed(tmp_path, n_cells=100, grid=None):
    net = BatchedC51(3, obs_dim(n_cells, 3), n_cells + 1, seed=0)
    if grid is not None:    # as the trainers write it
        net.metadata = {'mission': {'grid_width': grid.width, 'grid_height': grid.height,
                                    'resolution': grid.resolution}}
    path = str(tmp_path / 'fixed.pt')
    net.save(path)
    return path


def test_a_fixed_action_checkpoint_is_refused_on_another_grid(tmp_path):
    path = _fixed(tmp_path)
    p = PolicyParams(mode='greedy', checkpoint=path, n_drones=3, **OTHER)
    with pytest.raises(CheckpointError) as e:
        p.fit(make_policy(p.mode, **p.policy_kwargs()))
    assert str(e.value) == (f"{path}: a fixed-action C51 network (an output per cell) for a "
                            "grid of 100 cells cannot fly this mission's grid of 20 x 15 cells "
                            "of 30 m: train one on this grid, or fly a per-action-feature "
                            "learner (train preset cells)")
    same = PolicyParams(mode='greedy', checkpoint=path, n_drones=3)
    assert same.fit(make_policy(same.mode, **same.policy_kwargs())).learner.n_actions == 101
    # Where its metadata names its grid, the same number of cells elsewhere is no fit either.
    named = _fixed(tmp_path, grid=Grid())
    net = BatchedC51.load(named)
    net.fit_grid(Grid())
    with pytest.raises(CheckpointError, match='for a grid of 10 x 10 cells of 50 m cannot fly '
                       "this mission's grid of 10 x 10 cells of 30 m"):
        net.fit_grid(Grid(10, 10, 30.0), named)
    with pytest.raises(CheckpointError, match='of 20 x 5 cells of 50 m'):
        net.fit_grid(Grid(20, 5, 50.0), named)


def test_the_shipped_cell_feature_learner_flies_another_grid():
    p = PolicyParams(mode='greedy', checkpoint=SHIPPED, n_drones=3, **OTHER)
    policy = p.fit(make_policy(p.mode, **p.policy_kwargs()))
    env = SmogParallelEnv(n_drones=3, budgets=1000.0, **OTHER)
    assert policy.learner.n_actions == env.n_actions == 301
    m = run_episode(env, policy, seed=1)
    assert m['illegal_actions'] == 0 and m['steps'] > 5
    assert m['mae_analysis'] < 0.5 * m['mae_background']
    # and back on the default grid it is the committed network, unchanged
    policy.learner.fit_grid(Grid())
    assert policy.learner.n_actions == 101


@pytest.mark.parametrize('name', ['quick', 'cells_quick'])
def test_a_planner_trained_on_another_grid_says_its_grid(tmp_path, name):
    grid = Grid(6, 5, 40.0)
    cfg = preset(name, mission=MissionConfig(n_drones=2, budgets=300.0, grid_width=6,
                                             grid_height=5, resolution=40.0,
                                             scheme=preset(name).mission.scheme),
                 total_steps=60, eval_every=60, eval_episodes=1, checkpoint_every=60,
                 baselines=False, out=str(tmp_path / name),
                 c51=dict(preset(name).c51, learning_starts=20, batch_size=8))
    summary = train(cfg, log=lambda s: None)
    net = BatchedC51.load(summary['checkpoint'])
    assert net.n_actions == grid.n + 1 and net.metadata['mission']['grid_width'] == 6
    if net.cells:   # flies a bigger grid
        net.fit_grid(Grid(9, 7, 40.0))
        env = SmogParallelEnv(n_drones=2, budgets=300.0, grid_width=9, grid_height=7,
                              resolution=40.0)
        assert run_episode(env, LearnedPolicy(net), seed=0)['illegal_actions'] == 0
    else:
        with pytest.raises(CheckpointError, match='for a grid of 6 x 5 cells of 40 m'):
            net.fit_grid(Grid(9, 7, 40.0), summary['checkpoint'])


def test_the_experiments_fly_the_grid_asked_for():
    grid = Grid(20, 15, 30.0)
    settings = experiments_config.settings_of('hard', grid)
    assert [s.name for s in settings] == [s.name + '-grid20x15r30'
                                          for s in experiments_config.settings_of('hard')]
    s = settings[0]
    assert s.mission().grid == grid and Setting(**s.params()) == s
    # on the default grid the jobs' parameters are what results stored before grids had
    default = experiments_config.settings_of('hard')[0]
    assert 'grid_width' not in default.params() and experiments_config.settings_of('hard', Grid()) \
        == experiments_config.settings_of('hard')
    quick = experiments_config.EXPERIMENT_PRESETS['quick']
    jobs = experiments.jobs_for('planners', quick, '/tmp/x', grid)
    assert all(j.setting.endswith('-grid20x15r30') for j in jobs)
    for _, plumes in experiments._episodes(s, 0, 2):
        assert all(sc.grid == grid for sc in plumes.values())
    res = experiments.evaluate_policy(make_policy('lawnmower', seed=0), s, 0, 1)
    assert set(res) == {'train', 'heldout'} and np.all(np.array(res['train']['ratio']) > 0)


def test_the_command_lines_take_the_grid(tmp_path):
    from smog_planner.learning.train_cli import _config, _parser
    p = _parser()
    a = p.parse_args(['--grid', '20x15', '--resolution', '30'])
    assert _config(a, p, preset('quick')).mission.grid == Grid(20, 15, 30.0)
    with pytest.raises(SystemExit):
        p.parse_args(['--grid', '0x15'])
    assert experiments.main(['table', '--grid', '20x15', '--resolution', '-1',
                             '--out', str(tmp_path)]) == 2

