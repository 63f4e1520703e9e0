"""Navigation policies: legality over whole episodes, each policy's defining rule, and the
greedy-variance score against a brute-force re-run of BLUE."""
import numpy as np
import pytest

from smog_assimilator.blue import blue_analysis
from smog_common.grid import Grid
from smog_drone_sim.kinematics import LAND, Fleet
from smog_planner.env import SmogParallelEnv
from smog_planner.learning.c51 import BatchedC51
from smog_planner.observation import obs_dim
from smog_planner.planners.greedy import GreedyVariance, GreedyVariancePerMetre
from smog_planner.planners.policies import (
    Lawnmower,
    LearnedPolicy,
    RandomNavigation,
    make_policy,
    run_episode,
)
from smog_planner.planners.team_view import TeamView, view_from_env, view_from_state

GRID = Grid()
N_CELLS = GRID.n


def _policy(name, env):
    cfg = env.config
    if name == 'random':
        return RandomNavigation(seed=3)
    if name == 'lawnmower':
        return Lawnmower()
    if name == 'greedy_variance':
        return GreedyVariance(cfg.alpha, cfg.delta, cfg.v0)
    if name == 'greedy_variance_per_m':
        return GreedyVariancePerMetre(cfg.alpha, cfg.delta, cfg.v0)
    learner = BatchedC51(cfg.n_drones, obs_dim(env.grid.n, cfg.n_drones), env.grid.n + 1, seed=1)
    return LearnedPolicy(learner, epsilon=0.3, seed=2)


class _Checked:
    """Wraps a policy: every joint action is checked against the env's own mask."""

    def __init__(self, env, policy):
        self.env, self.policy, self.views = env, policy, []

    def joint_actions(self, view):
        acts = self.policy.joint_actions(view)
        mask = self.env.fleet.action_mask()
        assert acts.shape == (self.env.config.n_drones,) and acts.dtype == np.int64
        assert mask[np.arange(acts.size), acts].all(), (view.step, acts)
        self.views.append((view, acts))
        return acts


@pytest.mark.parametrize('budget', [1000.0, 2000.0])
@pytest.mark.parametrize('n_drones', [1, 2, 3])
@pytest.mark.parametrize('name', ['random', 'lawnmower', 'greedy_variance',
                                  'greedy_variance_per_m', 'learned'])
def test_only_legal_actions_and_episodes_finish(name, n_drones, budget):
    env = SmogParallelEnv(n_drones=n_drones, budgets=budget)
    for seed in (0, 1):
        checked = _Checked(env, _policy(name, env))
        m = run_episode(env, checked, seed)
        assert not env.agents and m['illegal_actions'] == 0
        assert m['steps'] == len(checked.views) > 0
        assert np.all(np.array(m['distance_per_drone']) <= budget + 1e-9)
        if name == 'random':
            _assert_distinct_targets(checked.views)


def _assert_distinct_targets(log):
    """A mover shares a target only when every one of its legal moves was already taken."""
    for view, acts in log:
        taken = set()
        for i, a in enumerate(acts):
            if a == view.land:
                continue
            if a in taken:
                assert set(np.flatnonzero(view.action_mask[i, :N_CELLS])) <= taken
            taken.add(int(a))


# --------------------------------------------------------------------------------- views
def test_view_from_env_is_the_env_state():
    env = SmogParallelEnv(budgets=(300.0, 2000.0, 2000.0))
    env.reset(seed=4)
    rng = np.random.default_rng(0)
    for _ in range(4):
        mask = env.fleet.action_mask()
        env.step({a: int(rng.choice(np.flatnonzero(mask[i])))
                  for i, a in enumerate(env.possible_agents) if a in env.agents})
    view = view_from_env(env, episode=7)
    assert (view.episode, view.step) == (7, 4)
    np.testing.assert_array_equal(view.action_mask, env.fleet.action_mask())
    np.testing.assert_array_equal(view.active, env.fleet.active)
    assert not view.active.all()  # the 300 m drone has landed: its row offers only land
    np.testing.assert_array_equal(view.observed_cells,
                                  env.assimilation.observed_cells)
    np.testing.assert_array_equal(view.x_a, env.assimilation.x_a)
    assert not view.x_a.flags.writeable
    # The learned policy sees exactly what the env hands its agents.
    obs = env._observations(env.possible_agents)
    want = np.stack([obs[a]['observation'] for a in env.possible_agents])
    from smog_planner.learning.c51 import BatchedC51
    enc = LearnedPolicy(BatchedC51(3, want.shape[1], env.n_actions)).observations(view)
    np.testing.assert_array_equal(enc, want)


def test_view_from_state_applies_the_budget_rule():
    x = np.zeros(N_CELLS)
    v = view_from_state(GRID, 0, 3, [0, 55, 99], [49.0, 50.0, 1e4], [True, True, False], x, x)
    assert v.action_mask[0].tolist() == [False] * N_CELLS + [True]  # cannot pay 50 m
    assert set(np.flatnonzero(v.action_mask[1])) == {45, 54, 56, 65}
    assert v.action_mask[2].tolist() == [False] * N_CELLS + [True]  # landed
    with pytest.raises(ValueError, match='one entry per drone'):
        view_from_state(GRID, 0, 0, [0, 1], [1.0], [True, True], x, x)
    with pytest.raises(ValueError, match='episode'):
        TeamView(GRID, -1, 0, v.cells, v.budgets, v.active, v.action_mask, x, x)


def _view(cells, budgets, active=None, observed=(), x_b=None, step=1, episode=0, grid=GRID):
    cells = np.asarray(cells)
    active = np.ones(cells.size, bool) if active is None else active
    z = np.zeros(grid.n)
    return view_from_state(grid, episode, step, cells, budgets, active, z, z, x_b=x_b,
                           observed_cells=observed)


# -------------------------------------------------------------------------------- random
def test_random_is_a_function_of_seed_episode_and_step():
    v = _view([0, 44, 99], [2000.0] * 3)
    a = RandomNavigation(5).joint_actions(v)
    np.testing.assert_array_equal(a, RandomNavigation(5).joint_actions(v))
    others = [RandomNavigation(5).joint_actions(_view([0, 44, 99], [2000.0] * 3, step=s))
              for s in range(2, 6)]
    assert any(not np.array_equal(a, o) for o in others)
    assert not np.array_equal(a, RandomNavigation(5).joint_actions(
        _view([0, 44, 99], [2000.0] * 3, episode=1)))
    assert not np.array_equal(a, RandomNavigation(6).joint_actions(v))


def test_random_avoids_teammates_picks_and_cells():
    # Drones 0 and 2 can each reach only cell 1 or their teammate 1's cell.
    g = Grid(width=3, height=1)
    for step in range(20):
        v = _view([0, 2, 1], [50.0, 50.0, 1e3], step=step, grid=g)
        a = RandomNavigation(0).joint_actions(v)
        # drone 0: legal {1}; excluding teammate cell 1 leaves nothing -> 1.
        # drone 1: legal {1}, already picked -> it must share (land is illegal).
        # drone 2: legal {0, 2}, both teammates' cells, neither picked -> either.
        assert a[0] == 1 and a[1] == 1 and a[2] in (0, 2)
    a = RandomNavigation(0).joint_actions(_view([0, 4, 2, 8], [1e3] * 4, grid=Grid(3, 3)))
    assert len(set(a.tolist())) == 4 and not set(a.tolist()) & {0, 4, 2, 8}


# ----------------------------------------------------------------------------- lawnmower
def _fly(policy, grid, start, budgets, steps):
    """Visited cells per drone when a Fleet follows the policy for `steps` slots."""
    fleet = Fleet(grid, budgets)
    fleet.reset(start)
    z = np.zeros(grid.n)
    path = [fleet.cells.copy()]
    for t in range(1, steps + 1):
        v = view_from_state(grid, 0, t, fleet.cells, fleet.budgets, fleet.active, z, z)
        a = policy.joint_actions(v)
        assert v.action_mask[np.arange(a.size), a].all()
        fleet.step(np.where(a == grid.n, LAND, a))
        path.append(fleet.cells.copy())
    return np.array(path)


def test_lawnmower_single_drone_flies_the_serpentine():
    serp = [c for r in range(10) for c in (range(r * 10, r * 10 + 10) if r % 2 == 0
                                          else range(r * 10 + 9, r * 10 - 1, -1))]
    np.testing.assert_array_equal(Lawnmower.serpentine(GRID), serp)
    path = _fly(Lawnmower(), GRID, [0], [1e6], 120)[:, 0]
    np.testing.assert_array_equal(path, (serp * 2)[:121])
    # From mid-grid it sweeps on, then comes back round for the cells it skipped.
    path = _fly(Lawnmower(), GRID, [15], [1e6], 99)[:, 0]
    p = serp.index(15)
    np.testing.assert_array_equal(path, serp[p:] + serp[:p])


def test_lawnmower_strips_are_disjoint_row_blocks():
    strips = Lawnmower.strips(GRID, 3)
    assert [sorted(set(s // 10)) for s in strips] == [[0, 1, 2, 3], [4, 5, 6], [7, 8, 9]]
    assert sorted(np.concatenate(strips).tolist()) == list(range(N_CELLS))
    small = Grid(width=4, height=2)
    s = Lawnmower.strips(small, 3)  # more drones than rows: the serpentine is cut in runs
    assert sorted(np.concatenate(s).tolist()) == list(range(8)) and all(x.size for x in s)
    # Three drones from random cells: after the transit slot each stays in its own strip.
    path = _fly(Lawnmower(), GRID, [95, 3, 50], [1e6] * 3, 60)
    for i, strip in enumerate(strips):
        assert set(path[1:, i].tolist()) <= set(strip.tolist())
    assert path[1, 0] == 35  # nearest strip-0 cell to 95 (row 9) is straight south, row 3


def test_lawnmower_within_budget():
    row = Grid(width=10, height=1)
    # At the strip's end the cycle restarts at cell 0 (450 m away): skip to the first
    # affordable cell of the lap, 7 (100 m), not the nearest one (8).
    assert Lawnmower().joint_actions(_view([9], [100.0], grid=row))[0] == 7
    assert Lawnmower().joint_actions(_view([9], [40.0], grid=row))[0] == row.n  # land
    # Out of its strip (rows 0-4) with no strip cell affordable: move towards it.
    a = Lawnmower().joint_actions(_view([99, 9, 0], [60.0, 60.0, 1e3]))
    assert a.tolist() == [89, 19, 70]  # strips rows 0-3, 4-6, 7-9


# ----------------------------------------------------------------------- greedy variance
def _brute_reductions(x_b, observed, alpha, delta, v0):
    """Total-variance drop of one more reading at each cell, by re-running BLUE."""
    def total(cells):
        cells = np.asarray(cells, dtype=np.int64)
        return blue_analysis(x_b, cells, x_b[cells], GRID.coords, alpha, delta, v0).variance.sum()
    base = total(observed)
    return np.array([base - total(list(observed) + [c]) for c in range(N_CELLS)])


@pytest.mark.parametrize('v0', [0.0, 2.0])
def test_greedy_variance_matches_brute_force_blue(v0):
    env = SmogParallelEnv(v0=v0)
    env.reset(seed=0)
    cfg = env.config
    # Drones 0 and 1 next to each other: drone 1 would pick drone 0's cell if it ignored it.
    observed = [12, 77, 40, 77]  # repeats are merged
    view = _view([33, 34, 90], [300.0, 300.0, 2000.0], observed=observed, x_b=env.x_b)
    pol = GreedyVariance(cfg.alpha, cfg.delta, v0)
    brute = _brute_reductions(env.x_b, observed, cfg.alpha, cfg.delta, v0)
    np.testing.assert_allclose(pol.variance_reductions(view), brute, rtol=1e-6,
                               atol=1e-9 * brute.max())
    acts = pol.joint_actions(view)
    legal = view.action_mask[:, :N_CELLS]
    first = int(np.argmax(np.where(legal[0], brute, -np.inf)))
    assert acts[0] == first
    alone = int(np.argmax(np.where(legal[1], brute, -np.inf)))
    assert alone == first  # the test only bites if the pick is contested
    brute2 = _brute_reductions(env.x_b, observed + [first], cfg.alpha, cfg.delta, v0)
    assert acts[1] == int(np.argmax(np.where(legal[1], brute2, -np.inf))) != first
    brute3 = _brute_reductions(env.x_b, observed + [first, int(acts[1])], cfg.alpha,
                               cfg.delta, v0)
    assert acts[2] == int(np.argmax(np.where(legal[2], brute3, -np.inf)))


def test_greedy_variance_needs_x_b():
    with pytest.raises(ValueError, match='x_b'):
        GreedyVariance(0.3, 0.014).joint_actions(_view([0], [1e3]))


def test_greedy_variance_maps_better_than_random():
    env = SmogParallelEnv()
    cfg = env.config
    greedy = [run_episode(env, GreedyVariance(cfg.alpha, cfg.delta, cfg.v0), s)['mae_analysis']
              for s in range(5)]
    rand = [run_episode(env, RandomNavigation(0), s)['mae_analysis'] for s in range(5)]
    assert np.mean(greedy) < np.mean(rand)


# --------------------------------------------------------------------- learned, factory
def test_learned_policy_is_the_learners_greedy_action():
    env = SmogParallelEnv()
    env.reset(seed=2)
    view = view_from_env(env, episode=1)
    learner = BatchedC51(3, obs_dim(N_CELLS, 3), N_CELLS + 1, seed=4)
    acts = LearnedPolicy(learner).joint_actions(view)
    q = np.where(view.action_mask, learner.q_values(LearnedPolicy(learner).observations(view)),
                 -np.inf)
    np.testing.assert_array_equal(acts, q.argmax(axis=1))
    explore = LearnedPolicy(learner, epsilon=1.0, seed=3)
    np.testing.assert_array_equal(explore.joint_actions(view), explore.joint_actions(view))
    with pytest.raises(ValueError, match='learner is for 3 drones'):
        LearnedPolicy(learner).joint_actions(_view([0], [1e3]))


def test_make_policy(tmp_path):
    assert isinstance(make_policy('random', seed=2), RandomNavigation)
    assert isinstance(make_policy('lawnmower'), Lawnmower)
    assert make_policy('greedy_variance', alpha=0.3, delta=0.014).params.alpha == 0.3
    learner = BatchedC51(3, obs_dim(N_CELLS, 3), N_CELLS + 1, seed=4)
    path = str(tmp_path / 'c51.ckpt')
    learner.save(path)
    pol = make_policy('greedy', checkpoint=path)
    env = SmogParallelEnv()
    env.reset(seed=1)
    view = view_from_env(env)
    np.testing.assert_array_equal(pol.joint_actions(view),
                                  LearnedPolicy(learner).joint_actions(view))
    with pytest.raises(ValueError, match='checkpoint'):
        make_policy('greedy')
    with pytest.raises(ValueError, match='unknown policy'):
        make_policy('ppo')


def test_run_episode_metrics():
    env = SmogParallelEnv(n_drones=2, budgets=(500.0, 800.0))
    m = run_episode(env, RandomNavigation(1), seed=3)
    assert m['distance_flown'] == pytest.approx(sum(m['distance_per_drone']))
    assert m['distance_per_drone'][0] <= 500.0 and m['distance_per_drone'][1] <= 800.0
    assert m['mae_background'] == env.assimilation.mae_background
    assert m['mae_analysis'] == env.assimilation.result.mae_analysis < m['mae_background']
    assert m['steps'] == env.step_count
    assert np.isfinite(m['team_return']) and m['decide_ms'] > 0
    again = run_episode(env, RandomNavigation(1), seed=3)
    assert {k: v for k, v in m.items() if k != 'decide_ms'} == \
        {k: v for k, v in again.items() if k != 'decide_ms'}   # all but the wall clock


def test_greedy_per_metre_scores_gain_by_the_flight_it_costs():
    env = SmogParallelEnv()
    env.reset(seed=0)
    cfg = env.config
    plain, per_m = GreedyVariance(cfg.alpha, cfg.delta, cfg.v0), \
        GreedyVariancePerMetre(cfg.alpha, cfg.delta, cfg.v0)
    view = view_from_env(env)
    gain = plain.variance_reductions(view)
    # Drone 0 moves first: its pick is the argmax of gain / max(distance, 50 m) over legal cells.
    d = env.grid.distances_from(int(view.cells[0]))
    score = np.where(view.action_mask[0, :env.grid.n], gain / np.maximum(d, 50.0), -np.inf)
    assert per_m.joint_actions(view)[0] == int(np.argmax(score))
    assert d[per_m.joint_actions(view)[0]] <= d[plain.joint_actions(view)[0]]


def test_greedy_per_metre_maps_better_than_greedy_on_the_default_mission():
    env = SmogParallelEnv()
    cfg = env.config
    results = {cls.__name__: [run_episode(env, cls(cfg.alpha, cfg.delta, cfg.v0), s)
                              for s in range(3)]
               for cls in (GreedyVariance, GreedyVariancePerMetre)}
    mae = {k: np.mean([r['mae_analysis'] for r in v]) for k, v in results.items()}
    steps = {k: np.mean([r['steps'] for r in v]) for k, v in results.items()}
    # Shorter hops buy more readings from the same 2000 m, and a better map.
    assert steps['GreedyVariancePerMetre'] > steps['GreedyVariance']
    assert mae['GreedyVariancePerMetre'] < mae['GreedyVariance'], mae
