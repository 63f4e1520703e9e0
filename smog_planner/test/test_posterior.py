"""The greedy planners' low-rank grid posterior (posterior.GridPosterior) against the dense
n x n computation it replaced, kept here as the reference: scores, action choices, repeats,
the cache across calls, the jitter rule, and the limits."""
import numpy as np
import pytest
from scipy.linalg import solve_triangular

from smog_assimilator.blue import BlueParams, factor
from smog_common.grid import Grid
from smog_drone_sim.background import correlation_matrix
from smog_planner.env import SmogParallelEnv
from smog_planner.planners.greedy import GreedyVariance, GreedyVariancePerMetre
from smog_planner.planners.posterior import GridPosterior, merged_keys
from smog_planner.planners.rollout import RolloutVariance
from smog_planner.planners.team_view import view_from_env, view_from_state


# ------------------------------------------------------------------ the dense reference
def _dense(view, params, extra=()):
    """(Pn, s, noise): the dense posterior the greedy planners kept before GridPosterior."""
    C = correlation_matrix(view.grid.coords, params.delta)
    sigma = params.sigma(np.asarray(view.x_b, dtype=np.float32).astype(np.float64))
    obs, counts = np.unique(np.concatenate([view.observed_cells, np.asarray(extra, np.int64)]),
                            return_counts=True)
    Pn, jit = C, params.jitter
    if obs.size:
        L, _, jit = factor(C[np.ix_(obs, obs)], params.v0 / (counts * sigma[obs] ** 2),
                           params.jitter)
        W = solve_triangular(L, C[obs], lower=True, check_finite=False)
        Pn = C - W.T @ W
    return Pn, sigma ** 2, np.maximum(params.v0 / sigma ** 2, jit)


def _dense_gains(Pn, s2, noise):
    return (s2 @ (Pn * Pn)) / (np.clip(np.diag(Pn), 0.0, None) + noise)


def _dense_actions(view, params, per_m):
    """joint_actions of the dense greedy (per metre or not)."""
    n = view.grid.n
    out = np.full(view.n_drones, n, np.int64)
    movers = [i for i in range(view.n_drones) if view.action_mask[i, :n].any()]
    if not movers:
        return out
    Pn, s2, noise = _dense(view, params)
    for i in movers:
        gain = _dense_gains(Pn, s2, noise)
        if per_m:
            gain = gain / np.maximum(view.grid.distances_from(int(view.cells[i])),
                                     view.grid.resolution)
        out[i] = c = int(np.argmax(np.where(view.action_mask[i, :n], gain, -np.inf)))
        col = Pn[:, c].copy()
        Pn = Pn - np.outer(col, col) / (max(col[c], 0.0) + noise[c])
    return out


def _episode_views(env, seed, actions):
    """Each slot's view of one episode, flown with actions(view)."""
    env.reset(seed=seed)
    while env.agents:
        view = view_from_env(env, seed)
        yield view
        acts = actions(view)
        env.step({a: int(acts[i]) for i, a in enumerate(env.possible_agents) if a in env.agents})


# ------------------------------------------------------------------------------ scores
# v0 = 3e-16 puts the floor (jitter 1e-10) between one and four readings of a cell at the
# background's sigma floor (1e-3), so merged repeats cross it.
MISSIONS = [dict(n_drones=3, budgets=2000.0), dict(n_drones=8, budgets=1500.0),
            dict(n_drones=3, budgets=400.0, v0=0.5), dict(n_drones=8, budgets=600.0, v0=2.0),
            dict(n_drones=3, budgets=3000.0, v0=3e-16)]


@pytest.mark.parametrize('mission', MISSIONS)
def test_variance_reductions_equal_the_dense_posterior(mission):
    env = SmogParallelEnv(**mission)
    m = env.config
    pol, params = GreedyVariance(m.alpha, m.delta, m.v0), BlueParams(m.alpha, m.delta, m.v0)
    rng = np.random.default_rng(7)
    worst_scale = worst_now = 0.0
    for seed in range(3):
        scale = None
        for view in _episode_views(env, seed, pol.joint_actions):
            # Extra cells as the learner's features pass them: new cells and repeats.
            extra = rng.choice(np.r_[view.observed_cells, np.arange(env.grid.n)], 3)
            for ex in ((), extra[:1], extra):
                want = _dense_gains(*_dense(view, params, ex))
                got = pol.variance_reductions(view, ex)
                scale = want.max() if scale is None else scale
                # Late on, every gain may be ~1e-9 of the first slot's: both carry rounding
                # of ~1e-16 of that scale, so that is the tolerance's scale; while the best
                # gain is >= 1e-3 of it, they agree to 1e-9 of the best gain as well.
                np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9 * scale)
                err = np.abs(got - want).max()
                worst_scale = max(worst_scale, err / scale)
                if want.max() >= 1e-3 * scale:
                    worst_now = max(worst_now, err / want.max())
    assert worst_scale < 1e-12 and worst_now < 1e-9, (worst_scale, worst_now)


def _long_double_scores(view, params, picks, drone, per_m):
    """Drone `drone`'s scores after the readings and this slot's `picks`, from the dense
    posterior built by Schur steps in long double (rounding ~1e-19 against float's 1e-16:
    good to ~1e-15 at cells not read, ~1e-9 at read ones when v0 = 0, checked against
    40-digit arithmetic)."""
    C = correlation_matrix(view.grid.coords, params.delta).astype(np.longdouble)
    sigma = params.sigma(np.asarray(view.x_b, np.float32).astype(np.float64))
    s2 = sigma.astype(np.longdouble) ** 2
    obs, counts = np.unique(view.observed_cells, return_counts=True)
    merged = np.maximum(params.v0 / (counts * s2[obs]), np.longdouble(params.jitter))
    noise = np.maximum(params.v0 / s2, np.longdouble(params.jitter))
    P = C
    for c, e in [*zip(obs, merged), *((c, noise[c]) for c in picks)]:
        col = P[:, c].copy()
        P = P - np.outer(col, col) / (max(col[c], 0) + e)
    gain = (s2 @ (P * P)) / (np.clip(np.diag(P), 0, None) + noise)
    if per_m:
        gain = gain / np.maximum(view.grid.distances_from(int(view.cells[drone])),
                                 view.grid.resolution)
    return gain


def _dense_erred(view, params, per_m, got, want):
    """Where the picks differ: the first drone that picks otherwise chooses among cells read
    already (this slot's picks included), whose gains are ~s_c jitter / 2 when v0 = 0 and
    which the dense posterior gets to ~1e-3 only (C - W^T W there is all cancellation),
    and its pick scores in long double at least as high as the dense one's."""
    i = int(np.flatnonzero(got != want)[0])
    picks = want[:i][want[:i] < view.grid.n]
    exact = _long_double_scores(view, params, picks, i, per_m)
    return (np.isin([got[i], want[i]], np.r_[view.observed_cells, picks]).all()
            and exact[got[i]] >= exact[want[i]] * (1 - 1e-8))


@pytest.mark.parametrize('per_m', [False, True])
@pytest.mark.parametrize('mission', MISSIONS)
def test_joint_actions_equal_the_dense_greedy(mission, per_m):
    env = SmogParallelEnv(**mission)
    m = env.config
    cls = GreedyVariancePerMetre if per_m else GreedyVariance
    pol, params = cls(m.alpha, m.delta, m.v0), BlueParams(m.alpha, m.delta, m.v0)
    slots, masked, departed = 0, 0, 0
    for seed in range(8):
        env.reset(seed=seed)
        while env.agents:
            view = view_from_env(env, seed)
            want, got = _dense_actions(view, params, per_m), pol.joint_actions(view)
            slots += 1
            masked += int((~view.action_mask[:, :env.grid.n]).any())
            if not np.array_equal(got, want):
                assert m.v0 == 0 and _dense_erred(view, params, per_m, got, want), (seed, view.step)
                departed += 1
            env.step({a: int(want[i]) for i, a in enumerate(env.possible_agents)
                      if a in env.agents})
    assert masked > 0 and departed <= max(1, slots // 50), (slots, masked, departed)


@pytest.mark.parametrize('mission,seed,step', [(MISSIONS[1], 0, 10), (MISSIONS[0], 1, 20),
                                               (MISSIONS[3], 2, 8)])
def test_the_rounding_bound_holds_and_exact_gains_remove_it(mission, seed, step):
    """Late in an episode the fast gains carry rounding of the terms r once held (1e-9 of
    them where the plume is read); gain_errors bounds it and exact_gains removes it."""
    env = SmogParallelEnv(**mission)
    m = env.config
    params = BlueParams(m.alpha, m.delta, m.v0)
    pol = GreedyVariance(m.alpha, m.delta, m.v0)
    for view in _episode_views(env, seed, pol.joint_actions):
        if view.step == step:
            break
    post = pol._observed(view)
    want = np.asarray(_long_double_scores(view, params, [], 0, False), np.float64)
    read = post._read >= 0
    assert read.any() and (~read).any()
    fast, bound, exact = post.gains(), post.gain_errors(), post.exact_gains(np.arange(env.grid.n))
    # With v0 = 0 a read cell's gain is all cancellation, ~1e-14 of an unread one's: there
    # both the long double (~1e-9) and exact_gains' float BLAS (1e-9 to 2e-8, by the CPU's
    # kernel) are good to a few 1e-8 only, still 1e-22 absolute and far inside the bound.
    rel = np.abs(exact / want - 1.0)
    assert rel[read].max() < 1e-7 and rel[~read].max() < 1e-12, (rel[read].max(),
                                                                 rel[~read].max())
    assert (np.abs(fast - np.where(read, exact, want)) <= 0.5 * bound).all()
    assert m.v0 > 0 or (np.abs(fast - want) > 1e-9 * want).any()  # there is some to bound


# ---------------------------------------------------------------------- repeats, cache
def test_merged_keys_add_the_precision_blue_merges():
    s = np.array([1e-6, 1.0, 4.0])
    cells = np.array([0, 1, 0, 2, 0, 1, 0, 0])
    for v0, jitter in ((0.0, 1e-10), (0.5, 1e-10), (3e-16, 1e-10)):
        rows, noise, keep = merged_keys(cells, s, v0, jitter)
        assert keep[:2].all() and (rows == cells[keep]).all()
        for c in range(3):
            count = (cells == c).sum()
            merged = max(v0 / (count * s[c]), jitter)
            np.testing.assert_allclose((1.0 / noise[rows == c]).sum(), 1.0 / merged,
                                       rtol=1e-12)
    # Unfloored repeats are plain readings: the key a pick of that cell has.
    rows, noise, _ = merged_keys(np.array([1, 1]), s, 0.5, 1e-10)
    assert noise.tolist() == [0.5, 0.5]
    assert merged_keys(np.array([1, 1]), s, 0.0, 1e-10)[0].tolist() == [1]


@pytest.mark.parametrize('v0', [0.0, 0.3])
def test_results_do_not_depend_on_what_was_asked_before(v0):
    views = []
    # A long episode first, so that the shared planner's arrays have grown past a fresh one's.
    for n_drones, budget, seed in ((8, 2000.0, 0), (3, 1200.0, 1), (3, 1200.0, 2)):
        env = SmogParallelEnv(n_drones=n_drones, budgets=budget, v0=v0)
        m = env.config
        views += list(_episode_views(env, seed, GreedyVariance(m.alpha, m.delta, m.v0)
                                     .joint_actions))
    assert views[0].x_b is not None and all((v.x_b == views[0].x_b).all() for v in views)
    rng = np.random.default_rng(3)
    # In order first (the slot-to-slot reuse), then at random, with extra cells.
    calls = [(v, ()) for v in views] + [
        (views[i], tuple(rng.integers(0, env.grid.n, rng.integers(0, 3))))
        for i in rng.integers(0, len(views), 60)]
    shared = GreedyVariancePerMetre(m.alpha, m.delta, m.v0)
    for view, extra in calls:
        fresh = GreedyVariancePerMetre(m.alpha, m.delta, m.v0)
        assert (shared.variance_reductions(view, extra)
                == fresh.variance_reductions(view, extra)).all()
        assert (shared.joint_actions(view) == fresh.joint_actions(view)).all()


def test_a_slots_picks_are_the_next_slots_rows(monkeypatch):
    env = SmogParallelEnv(n_drones=3, budgets=1000.0)
    m = env.config
    pol = GreedyVariancePerMetre(m.alpha, m.delta, m.v0)
    appended = []
    real = GridPosterior._append

    def counting(self, c, e, strict=False):
        appended.append(c)
        return real(self, c, e, strict)
    monkeypatch.setattr(GridPosterior, '_append', counting)
    views = list(_episode_views(env, 0, pol.joint_actions))
    obs = views[-1].observed_cells
    assert np.unique(obs).size == obs.size  # no repeats: every pick is read as it was scored
    # Step 0's readings, then one row per pick: no slot recomputes what it read.
    assert len(appended) == obs.size


# ------------------------------------------------------------------- grids, jitter, limits
@pytest.mark.parametrize('grid', [Grid(width=12, height=7, resolution=30.0),
                                  Grid(width=1, height=9, resolution=20.0),
                                  Grid(width=25, height=30, resolution=20.0)])
def test_other_grids_equal_the_dense_posterior(grid):
    rng = np.random.default_rng(grid.n)
    params = BlueParams(0.3, 0.014, 0.2)
    pol = GreedyVariancePerMetre(params.alpha, params.delta, params.v0)
    x_b = rng.gamma(0.5, 20.0, grid.n) * (rng.random(grid.n) < 0.7)
    N = 3
    cells = rng.choice(grid.n, N, replace=False)
    observed = list(cells)
    for step in range(4):
        view = view_from_state(grid, 0, step, cells, np.full(N, 5e3), np.ones(N, bool),
                               np.zeros(grid.n), np.ones(grid.n), x_b=x_b,
                               observed_cells=observed)
        want = _dense_gains(*_dense(view, params))
        np.testing.assert_allclose(pol.variance_reductions(view), want, rtol=1e-9,
                                   atol=1e-12 * want.max())
        got = pol.joint_actions(view)
        assert (got == _dense_actions(view, params, True)).all()
        cells = got
        observed += list(got)


def test_jitter_is_raised_as_blue_factor_raises_it():
    # delta = 0: C is all ones, and without a jitter C[o, o] is singular.
    grid = Grid(width=4, height=3)
    params = BlueParams(0.3, 0.0, 0.0, jitter=0.0)
    sigma = np.linspace(1.0, 2.0, grid.n)
    post = GridPosterior(grid, params, sigma)
    post.observe([0, 5, 7, 5], 4)
    C = np.ones((3, 3))
    assert post.jitter == factor(C, np.zeros(3), 0.0)[2] == 1e-12


def test_a_large_grid_plans_and_the_limits_are_named():
    grid = Grid(width=101, height=100, resolution=20.0)  # over the dense planner's 10^4
    rng = np.random.default_rng(0)
    N = 8
    cells = rng.choice(grid.n, N, replace=False)
    view = view_from_state(grid, 0, 1, cells, np.full(N, 500.0), np.ones(N, bool),
                           np.zeros(grid.n), np.ones(grid.n), x_b=rng.gamma(0.5, 20.0, grid.n),
                           observed_cells=np.r_[cells, rng.choice(grid.n, 40)])
    acts = GreedyVariancePerMetre(0.3, 0.014).joint_actions(view)
    assert view.action_mask[np.arange(N), acts].all() and np.unique(acts).size == N
    with pytest.raises(ValueError, match='ROLLOUT_MAX_N = 10000'):
        RolloutVariance(0.3, 0.014).joint_actions(view)
    post = GridPosterior(grid, BlueParams(0.3, 0.014), np.ones(grid.n), max_bytes=1 << 16)
    with pytest.raises(MemoryError, match='POSTERIOR_MAX_BYTES'):
        post.observe([0], 1)
