"""learner_factory.py: a drone's online learner, fresh, resumed from its own generations or
from a shipped checkpoint's row; its files, TensorBoard scalars and reward scale."""
import dataclasses
import json
import os

import numpy as np
import pytest
import torch

from smog_assimilator.blue import BlueParams
from smog_common.grid import Grid
from smog_planner.learning.checkpoint import CheckpointError
from smog_planner.learning.learner import Learner
from smog_planner.learning.learner_factory import LearnerPlan
from smog_planner.learning.online import generations
from smog_planner.observation import obs_dim
from smog_planner.params import PolicyParams
from smog_planner.planners.features import N_FEATURES, CellFeatures

GRID = Grid(3, 3, 50.0)
X_B = np.linspace(1.0, 9.0, GRID.n)
N = 3


@pytest.fixture(autouse=True)
def _threads():
    """A plan sets torch's threads to the node's: the worker's other tests keep theirs."""
    threads = torch.get_num_threads()
    yield
    torch.set_num_threads(threads)


def params(**changes):
    return PolicyParams(**dict(mode='train', preset='quick', grid_width=3, grid_height=3,
                               resolution=50.0, budget=500.0, seed=4) | changes)


def build(p, agent=1, n=N):
    said = []
    learner = LearnerPlan.of(p, X_B, GRID, n).build(
        f'drone_{agent}', agent, lambda line: said.append(('info', line)),
        lambda line: said.append(('warn', line)))
    return learner, said


def feed(online, steps=4):
    mask = np.ones(online.learner.net.n_actions, bool)
    rng = np.random.default_rng(0)
    for t in range(steps + 1):
        online.slot(0, t, False, rng.random(online.learner.net.obs_dim), mask, t < steps,
                    None if t == 0 else 1.0, t == steps)


def same_weights(a, b):
    return all(torch.equal(x, y) for x, y in zip(a.net.params, b.net.params))


def test_the_plan_is_the_presets_for_the_mission():
    plan = LearnerPlan.of(params(), X_B, GRID, N)
    assert plan.features is None and (plan.obs_dim, plan.n_actions) == (obs_dim(9, N), 10)
    assert plan.cfg.mission == params().mission(N) and plan.cfg.preset == 'quick'
    cells = LearnerPlan.of(params(preset='cells_quick', scheme='difference_bounded'), X_B,
                           GRID, N)
    assert isinstance(cells.features, CellFeatures) and cells.obs_dim == 10 * N_FEATURES


def test_without_run_dir_a_fresh_learner_of_the_drones_row_keeps_nothing():
    p = params()
    learner, said = build(p)
    plan = learner.plan
    assert same_weights(learner.online.learner,
                        Learner.create(plan.obs_dim, plan.n_actions, plan.c51, p.seed, [1]))
    assert learner.online.learner.net.agents == (1,) and learner.online.land == GRID.n
    assert said[0][0] == 'info' and said[0][1].startswith(
        'drone_1: online training from scratch, preset quick, support [')
    assert said[1:] == [('warn', 'drone_1: no run_dir: online training keeps no checkpoint')]
    assert learner.writer is None and learner.online.folder is None
    assert learner.online.learner.net.metadata == {
        'trainer': 'policy mode train', 'mission': dataclasses.asdict(p.mission(N))}


def test_a_restarted_drone_resumes_from_its_newest_generation(tmp_path):
    p = params(run_dir=str(tmp_path), checkpoint_every=0)
    first, _ = build(p)
    assert json.loads((tmp_path / 'drone_1' / 'params.json').read_text()) == \
        json.loads(json.dumps(dataclasses.asdict(p)))
    feed(first.online)
    first.close()                                  # keeps what it learnt, flushes its scalars
    assert os.listdir(tmp_path / 'tb' / 'drone_1')
    (gen,) = generations(str(tmp_path / 'drone_1'))
    again, said = build(p)
    assert said[0] == ('info', f'drone_1: resuming online training from {gen} (step 4)')
    assert (again.online.checkpoint, again.online.last_return) == (gen, 4.0)
    assert again.online.learner.steps == 4 and same_weights(again.online.learner,
                                                            first.online.learner)
    again.close()


def test_another_missions_generation_is_set_aside_and_a_fresh_learner_made(tmp_path):
    p = params(run_dir=str(tmp_path))
    other, _ = build(p, n=2)                       # a fleet of 2: another observation size
    feed(other.online)
    other.close()
    (gen,) = generations(str(tmp_path / 'drone_1'))
    learner, said = build(p)
    assert said[0][0] == 'warn' and said[0][1].startswith(f'checkpoint {gen} refused')
    assert 'from scratch' in said[1][1] and learner.online.learner.steps == 0
    assert generations(str(tmp_path / 'drone_1')) == []
    assert os.path.isdir(tmp_path / 'drone_1' / f'refused_{os.path.basename(gen)}')
    learner.close()


def test_a_shipped_checkpoint_gives_the_drone_its_row(tmp_path):
    plan = LearnerPlan.of(params(), X_B, GRID, N)
    team = Learner.create(plan.obs_dim, plan.n_actions, plan.c51, 7, [0, 1, 2])
    path = str(tmp_path / 'team.pt')
    team.net.save(path)
    learner, said = build(params(init_checkpoint=path), agent=2)
    assert said[0] == ('info', f'drone_2: online training from {path} (row 2, step 0)')
    for row, mine in zip(team.net.params, learner.online.learner.net.params):
        torch.testing.assert_close(mine[0], row[2], rtol=0, atol=0)
    other = str(tmp_path / 'other.pt')
    Learner.create(plan.obs_dim + 1, plan.n_actions, plan.c51, 7, [0, 1, 2]).net.save(other)
    with pytest.raises(CheckpointError):
        build(params(init_checkpoint=other))


def test_rewards_are_divided_by_the_mean_prior_deviation_with_reward_norm():
    quick, _ = build(params())
    assert quick.reward_scale(X_B) == 1.0
    cells, _ = build(params(preset='cells_quick', scheme='difference_bounded'))
    p = params()
    sigma = float(BlueParams(alpha=p.alpha, delta=p.delta).sigma(X_B).mean())
    assert cells.reward_scale(X_B) == sigma != 1.0
    changed = X_B * 4                               # a new plume: a new x_b, a new scale
    assert cells.reward_scale(changed) == pytest.approx(4 * sigma)
    assert cells.reward_scale(X_B) == sigma
