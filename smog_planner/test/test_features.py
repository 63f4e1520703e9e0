"""features.CellFeatures: what the cell-feature learner sees, checked against its meaning."""
import numpy as np
import pytest

from smog_planner.env import SmogParallelEnv
from smog_planner.learning.c51 import BatchedC51
from smog_planner.learning.c51_config import C51Config
from smog_planner.planners.features import N_FEATURES, CellFeatures
from smog_planner.planners.greedy import GreedyVariance, GreedyVariancePerMetre
from smog_planner.planners.policies import LearnedPolicy
from smog_planner.planners.team_view import view_from_env


def _view(steps=3, seed=2, **kw):
    env = SmogParallelEnv(**kw)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        mask = env.fleet.action_mask()
        env.step({a: int(rng.choice(np.flatnonzero(mask[i, :-1]) if mask[i, :-1].any()
                                    else [env.grid.n]))
                  for i, a in enumerate(env.possible_agents) if a in env.agents})
    return env, view_from_env(env)


def test_layout_and_the_land_row():
    env, view = _view()
    m = env.config
    f = CellFeatures(m.alpha, m.delta, m.v0)(view)
    n, N = env.grid.n, m.n_drones
    assert f.shape == (N, (n + 1) * N_FEATURES) and f.dtype == np.float32
    t = f.reshape(N, n + 1, N_FEATURES)
    assert np.isfinite(t).all()
    land = t[:, n]
    assert (land[:, 12] == 1).all() and (t[:, :n, 12] == 0).all()
    assert (np.delete(land, [5, 12], axis=1) == 0).all()
    np.testing.assert_array_equal(t[:, :n, 11], view.action_mask[:, :n])
    assert (t[:, :, 5] == t[:, :1, 5]).all()  # the budget, on every row


def test_scores_are_the_greedy_planners_scores():
    env, view = _view()
    m = env.config
    t = CellFeatures(m.alpha, m.delta, m.v0)(view).reshape(m.n_drones, env.grid.n + 1, -1)
    g = GreedyVariance(m.alpha, m.delta, m.v0).variance_reductions(view)
    legal = view.action_mask[0, :-1]
    np.testing.assert_allclose(t[0, :-1, 0], g / g[legal].max(), rtol=1e-5)
    np.testing.assert_allclose(t[0, :-1, 1], g / view.variance.sum(), rtol=1e-5)
    # drone 0 of the cost-aware greedy picks the best legal cell of feature 2
    pick = GreedyVariancePerMetre(m.alpha, m.delta, m.v0).joint_actions(view)[0]
    assert pick == int(np.argmax(np.where(legal, t[0, :-1, 2], -np.inf)))
    assert t[0, :-1, 2][legal].max() == pytest.approx(1.0)


def test_distances_visits_and_teammates():
    env, view = _view(steps=2)
    m, grid = env.config, env.grid
    t = CellFeatures(m.alpha, m.delta, m.v0)(view).reshape(m.n_drones, grid.n + 1, -1)
    diag = np.hypot(grid.width, grid.height) * grid.resolution
    d0 = grid.distances_from(int(view.cells[0]))
    np.testing.assert_allclose(t[0, :-1, 3], d0 / diag, rtol=1e-6)
    np.testing.assert_allclose(t[0, :-1, 4], np.minimum(d0 / view.budgets[0], 2), rtol=1e-6)
    near = np.minimum(grid.distances_from(int(view.cells[1])),
                      grid.distances_from(int(view.cells[2])))
    np.testing.assert_allclose(t[0, :-1, 9], near / diag, rtol=1e-6)
    counts = np.bincount(view.observed_cells, minlength=grid.n)
    np.testing.assert_allclose(t[0, :-1, 10], np.minimum(counts, 3) / 3, rtol=1e-6)
    _, alone = _view(n_drones=1)
    f = CellFeatures(m.alpha, m.delta, m.v0)(alone).reshape(1, grid.n + 1, -1)
    assert (f[0, :-1, 9] == 1).all()


def test_a_cell_feature_learner_flies_from_its_checkpoints_mission(tmp_path):
    env, view = _view()
    A = env.n_actions
    net = BatchedC51(3, A * N_FEATURES, A, C51Config(cell_features=N_FEATURES, hidden=(8,)))
    with pytest.raises(ValueError, match='mission'):
        LearnedPolicy(net)
    net.metadata = {'mission': {'alpha': 0.3, 'delta': 0.014, 'v0': 0.0}}
    net.save(str(tmp_path / 'c.pt'))
    pol = LearnedPolicy(BatchedC51.load(str(tmp_path / 'c.pt')))
    assert pol.needs_background
    acts = pol.joint_actions(view)
    assert all(view.action_mask[i, a] for i, a in enumerate(acts))


def test_teammates_picks_count_as_read_and_as_where_they_will_be():
    env, view = _view(steps=1)
    m, grid = env.config, env.grid
    feats = CellFeatures(m.alpha, m.delta, m.v0)
    c = int(np.flatnonzero(view.action_mask[0, :-1])[0])
    t = feats(view, [c]).reshape(m.n_drones, grid.n + 1, -1)
    g = GreedyVariance(m.alpha, m.delta, m.v0).variance_reductions(view, [c])
    legal = view.action_mask[1, :-1]
    np.testing.assert_allclose(t[1, :-1, 0], g / g[legal].max(), rtol=1e-5)
    counts = np.bincount(np.append(view.observed_cells, c), minlength=grid.n)
    np.testing.assert_allclose(t[1, :-1, 10], np.minimum(counts, 3) / 3, rtol=1e-6)
    diag = np.hypot(grid.width, grid.height) * grid.resolution
    near = np.minimum(grid.distances_from(c), grid.distances_from(int(view.cells[2])))
    np.testing.assert_allclose(t[1, :-1, 9], near / diag, rtol=1e-6)
    # a landing pick (action n) changes nothing
    np.testing.assert_array_equal(feats(view, [grid.n]), feats(view))


def test_a_drones_row_alone_equals_its_row_among_all():
    env, view = _view(steps=1)
    m = env.config
    feats = CellFeatures(m.alpha, m.delta, m.v0)
    for picks in ([], [int(np.flatnonzero(view.action_mask[0, :-1])[0])]):
        whole = feats(view, picks)
        for i in range(view.n_drones):
            alone = feats(view, picks, (i,))
            np.testing.assert_array_equal(alone[i], whole[i])
            assert not np.delete(alone, i, axis=0).any()


def test_drones_act_in_turn_each_on_its_teammates_picks():
    from smog_planner.planners.features import act_in_turn
    env, view = _view(steps=1)
    m, A = env.config, env.n_actions
    net = BatchedC51(3, A * N_FEATURES, A, C51Config(cell_features=N_FEATURES, hidden=(16,)),
                     seed=4)
    feats = CellFeatures(m.alpha, m.delta, m.v0)
    seen_picks = []

    def encode(picks):
        seen_picks.append(list(picks))
        return feats(view, picks)
    rngs = [np.random.default_rng(a) for a in range(3)]
    acts, seen = act_in_turn(net, encode, view.action_mask, 0.0, rngs, view.active)
    assert seen_picks == [[], [acts[0]], [acts[0], acts[1]]]
    for j in range(3):
        want = feats(view, acts[:j])[j]
        np.testing.assert_array_equal(seen[j], want)
        q = np.where(view.action_mask[j], net.q_values(feats(view, acts[:j]))[j], -np.inf)
        assert acts[j] == int(np.argmax(q))
    # each row draws from its own Generator only, as a joint act does
    r1 = [np.random.default_rng(a) for a in range(3)]
    act_in_turn(net, encode, view.action_mask, 0.5, r1, view.active)
    r2 = [np.random.default_rng(a) for a in range(3)]
    net.act(feats(view), view.action_mask, 0.5, r2, view.active)
    assert [g.random() for g in r1] == [g.random() for g in r2]
