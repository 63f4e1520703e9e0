"""The rollout planner: its batched futures against a dense re-simulation of the base policy,
its legality, and rollout's promise (never more posterior variance than its base policy)."""
import numpy as np
import pytest

from smog_drone_sim.kinematics import legal_moves
from smog_planner.env import SmogParallelEnv
from smog_planner.planners.greedy import GreedyVariancePerMetre
from smog_planner.planners.policies import make_policy, run_episode
from smog_planner.planners.rollout import RolloutVariance
from smog_planner.planners.team_view import view_from_env


def _dense_future(base, view, P, drone, target, cells, budgets, landed, slots):
    """One future, the obvious way: the dense posterior updated reading by reading, the base
    policy's score recomputed from it at every move."""
    grid, n, N = view.grid, view.grid.n, view.n_drones
    P, cells, budgets, landed = P.copy(), cells.copy(), budgets.copy(), landed.copy()
    _, sigma, jit = base._posterior(view)
    s2, noise = sigma ** 2, base._noise(sigma, jit)
    dist = grid.distances_from(np.arange(n)).reshape(n, n)

    def move(j, c=None):
        costs = dist[cells[j]]
        if c is None:
            legal = legal_moves(costs, budgets[j], landed[j])
            if not legal.any():
                landed[j] = True
                return
            score = base._reductions(P, s2, noise) / np.maximum(costs, grid.resolution)
            c = int(np.argmax(np.where(legal, score, -np.inf)))
        budgets[j] = max(budgets[j] - costs[c], 0.0)
        cells[j] = c
        col = P[:, c].copy()
        P[:] -= np.outer(col, col) / (max(col[c], 0.0) + noise[c])

    move(drone, target)
    for j in range(drone + 1, N):
        move(j)
    for _ in range(slots):
        for j in range(N):
            move(j)
    return float(np.clip(np.diag(P), 0, None) @ s2)


@pytest.mark.parametrize('horizon', [0, 1, 3])
def test_batched_futures_equal_the_dense_simulation(horizon):
    env = SmogParallelEnv(n_drones=3, budgets=400.0, v0=0.5, sensor_noise=0.7)
    env.reset(seed=4)
    for _ in range(2):  # some readings already taken
        view = view_from_env(env, 4)
        acts = GreedyVariancePerMetre(env.config.alpha, env.config.delta).joint_actions(view)
        env.step({a: int(acts[i]) for i, a in enumerate(env.possible_agents)})
    view = view_from_env(env, 4)
    cfg = env.config
    planner = RolloutVariance(cfg.alpha, cfg.delta, cfg.v0, horizon=horizon, candidates=0)
    P, sigma, jit = planner._posterior(view)
    s2, noise = sigma ** 2, planner._noise(sigma, jit)
    grid, n = view.grid, view.grid.n
    dist = grid.distances_from(np.arange(n)).reshape(n, n)
    cand = np.flatnonzero(view.action_mask[0, :n])
    landed = np.zeros(3, bool)
    got = planner._values(P, s2, noise, dist, grid.resolution, cand, 0, view.cells.copy(),
                          view.budgets.copy(), landed)
    slots = horizon - 1 if horizon else 20
    want = [_dense_future(planner, view, P, 0, int(c), view.cells.copy(), view.budgets.copy(),
                          landed, slots) for c in cand]
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)
    assert np.ptp(want) > 1.0   # the candidates' futures do differ


@pytest.mark.parametrize('n_drones,budget,noise', [(1, 600.0, 0.0), (3, 500.0, 1.0),
                                                   (2, 1000.0, 0.0)])
def test_legal_moves_and_never_more_variance_than_its_base_policy(n_drones, budget, noise):
    env = SmogParallelEnv(n_drones=n_drones, budgets=budget, sensor_noise=noise, v0=noise ** 2)
    cfg = env.config
    base = make_policy('greedy_variance_per_m', alpha=cfg.alpha, delta=cfg.delta, v0=cfg.v0)
    rollout = make_policy('rollout_variance', alpha=cfg.alpha, delta=cfg.delta, v0=cfg.v0,
                          horizon=0)
    for seed in range(3):
        final = {}
        for name, policy in (('base', base), ('rollout', rollout)):
            m = run_episode(env, policy, seed)
            assert m['illegal_actions'] == 0 and not env.agents
            assert max(m['distance_per_drone']) <= budget + 1e-9
            final[name] = float(env.assimilation.result.variance.sum())
        assert final['rollout'] <= final['base'] * (1 + 1e-9), (seed, final)


def test_the_policy_node_defaults_are_the_planners():
    import inspect

    from smog_planner.params import PolicyParams
    sig = inspect.signature(RolloutVariance).parameters
    for name in ('horizon', 'candidates'):
        assert getattr(PolicyParams(), name) == sig[name].default, name


def test_bad_arguments_are_refused():
    for kw in ({'horizon': -1}, {'candidates': 1.5}, {'horizon': True}):
        with pytest.raises(ValueError, match='integer >= 0'):
            RolloutVariance(0.3, 0.014, **kw)
