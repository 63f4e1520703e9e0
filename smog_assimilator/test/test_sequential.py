"""SequentialBlue against blue_analysis re-solved slot by slot, and Assimilation using it.

Tolerance: 1e-9 of the map's scale (max |x_a| for maps, means and rewards; the largest
prior variance max sigma^2 for the variance); the differences seen are ~1e-15.
"""
import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.linalg import LinAlgError, cholesky, solve_triangular

from smog_assimilator import blue as blue_mod
from smog_assimilator import sequential as seq_mod
from smog_assimilator.assimilation import SCHEMES, Assimilation, AssimilationConfig
from smog_assimilator.blue import BlueParams, blue_analysis
from smog_assimilator.sequential import SequentialBlue, _diag_updates
from smog_common.grid import Grid

TOL = 1e-9


def _field(n, rng):
    truth = rng.uniform(0.0, 50.0, n)
    x_b = truth * (1 + 0.3 * np.abs(rng.standard_normal(n)))
    x_b[rng.choice(n, 3, replace=False)] = 0.0  # sigma floor cells
    return truth, x_b


def _flights(grid, n_drones, slots, rng):
    """Per slot (cells, sensed): random walks (stays and shared cells = repeats), some drones
    not sensing, and one slot where nobody senses."""
    w, h = grid.width, grid.height
    col, row = rng.integers(0, w, n_drones), rng.integers(0, h, n_drones)
    out = []
    for t in range(slots):
        if t:
            col = np.clip(col + rng.integers(-1, 2, n_drones), 0, w - 1)
            row = np.clip(row + rng.integers(-1, 2, n_drones), 0, h - 1)
        sensed = rng.random(n_drones) < 0.85
        if t == slots // 2:
            sensed[:] = False
        if t == 0:
            sensed[0] = True
        out.append((row * w + col, sensed))
    return out


def _check_result(res, ref, groups):
    scale = np.abs(ref.x_a).max()
    assert_allclose(res.x_a, ref.x_a, rtol=0, atol=TOL * scale)
    assert_allclose(res.variance, ref.variance, rtol=0, atol=TOL * (ref.sigma ** 2).max())
    assert_allclose(res.counterfactual_means(groups), ref.counterfactual_means(groups), rtol=0,
                    atol=TOL * scale)
    assert_allclose(res.counterfactuals(groups), ref.counterfactuals(groups), rtol=0,
                    atol=TOL * scale)
    assert res.jitter_used == ref.jitter_used


def _episode_vs_batch(grid, v0, n_drones, slots, seed):
    rng = np.random.default_rng(seed)
    truth, x_b = _field(grid.n, rng)
    params = BlueParams(alpha=0.3, delta=0.014, v0=v0)
    seq = SequentialBlue(x_b, grid.coords, params)
    res, cells, y = seq.start(), [], []
    for where, sensed in _flights(grid, n_drones, slots, rng):
        c = where[sensed]
        reading = truth[c] + (np.sqrt(v0) * rng.standard_normal(c.size) if v0 else 0.0)
        m = len(cells)
        cells, y = cells + c.tolist(), y + reading.tolist()
        # Each new reading alone, this slot's readings together, an older reading (a partly
        # removed merged cell) and nothing.
        groups = [[m + j] for j in range(c.size)] + [list(range(m, len(cells))), [m // 2], []]
        res = seq.extend(res, c, reading, groups=groups)
        ref = blue_analysis(x_b, np.array(cells, dtype=int), np.array(y), grid.coords, 0.3, 0.014,
                            v0, groups=groups, compute_variance=True)
        _check_result(res, ref, groups)
        assert_allclose(res.counterfactuals(), ref.counterfactuals(), rtol=0,
                        atol=TOL * np.abs(ref.x_a).max())
    assert seq.refactored == 0
    return res


@pytest.mark.parametrize('v0', [0.0, 0.5])
@pytest.mark.parametrize('n_drones', [3, 8])
@pytest.mark.parametrize('seed', [0, 1, 2])
def test_default_grid_whole_episode(v0, n_drones, seed):
    res = _episode_vs_batch(Grid(), v0, n_drones, 30, seed)
    assert (res.obs_counts > 1).any()  # repeats happened


@pytest.mark.parametrize('v0,res', [(0.0, 50.0), (0.5, 50.0), (0.5, 20.0)])
def test_non_square_grid(v0, res):
    _episode_vs_batch(Grid(13, 7, res), v0, 8, 20, 5)


def test_50x50_grid_a_few_slots():
    _episode_vs_batch(Grid(50, 50, 50.0), 0.5, 8, 5, 6)


def test_point_coords_and_jitter_escalation_fall_back():
    """Coincident points with jitter 0: the batch raises the jitter, so that slot (and every
    later one while it stays raised) is the batch re-solve."""
    coords = np.array([[0.0, 0.0], [0.0, 0.0], [100.0, 0.0], [250.0, 30.0], [40.0, 90.0]])
    x_b = np.array([10.0, 10.0, 20.0, 5.0, 8.0])
    params = BlueParams(alpha=0.3, delta=0.01, v0=0.0, jitter=0.0)
    seq = SequentialBlue(x_b, coords, params)
    slots = [[2, 4], [0], [1, 3], [0, 2]]
    res, cells = seq.start(), []
    for t, c in enumerate(slots):
        m = len(cells)
        cells += c
        y = np.array([12.0 + i for i in cells])
        groups = [[m + j] for j in range(len(c))]
        res = seq.extend(res, c, y[m:], groups=groups)
        ref = blue_analysis(x_b, np.array(cells), y, coords, 0.3, 0.01, params=params,
                            groups=groups, compute_variance=True)
        assert res.grid is None
        _check_result(res, ref, groups)
        assert seq.refactored == max(0, t - 1)  # slot 2 brings the coincident cell 1
    assert res.jitter_used > 0.0


def test_extend_leaves_prev_as_it_was():
    grid = Grid()
    rng = np.random.default_rng(3)
    truth, x_b = _field(grid.n, rng)
    seq = SequentialBlue(x_b, grid.coords, BlueParams(alpha=0.3, delta=0.014, v0=0.5))
    prev = seq.extend(seq.start(), [1, 2, 3, 40], truth[[1, 2, 3, 40]])
    keep = {name: np.array(getattr(prev, name), copy=True)
            for name in ('x_a', 'variance', '_chol', '_q', '_w', '_s', '_noise', '_ybar',
                         'obs_counts', 'obs_cells')}
    with pytest.raises(ValueError, match='NaN'):
        seq.extend(prev, [1, 5], [1.0, np.nan])
    nxt = seq.extend(prev, [1, 2, 77], [1.0, 2.0, 3.0])  # repeats lower the noise: downdates
    assert nxt.obs_cells.size == 5
    for name, value in keep.items():
        np.testing.assert_array_equal(getattr(prev, name), value, err_msg=name)


@pytest.mark.parametrize('rows', [[5], [0], [69], [3, 0, 40, 3, 69, 1, 33, 2]])
def test_diag_updates_are_the_cholesky_of_the_changed_matrix(rows):
    """Up- and downdates, blocks of 32 columns, a row changed twice."""
    rng = np.random.default_rng(7)
    X = rng.standard_normal((70, 70))
    A = X @ X.T / 70 + np.eye(70)
    L = np.array(cholesky(A, lower=True), order='F')
    deltas = 0.5 * A[rows, rows] * np.where(np.arange(len(rows)) % 3 == 1, 1.0, -0.5)
    for p, d in zip(rows, deltas):
        A[p, p] += d
    _diag_updates(L, np.array(rows), deltas, solve_triangular(L, np.eye(70)[:, rows], lower=True))
    assert_allclose(L, cholesky(A, lower=True), rtol=0, atol=1e-12)
    assert not np.triu(L, 1).any()
    with pytest.raises(LinAlgError):
        _diag_updates(L, np.array([3]), np.array([-2 * A[3, 3]]),
                      solve_triangular(L, np.eye(70)[:, [3]], lower=True))


# ------------------------------------------------------------------------ Assimilation
def _resolving(a):
    """Today's Assimilation: BLUE re-solved from all readings every slot."""
    seq = a._seq

    def extend(prev, cells, y, groups=None):
        return seq.resolve(np.concatenate([prev.obs_cells[prev._inverse], cells]),
                           np.concatenate([prev._y, y]), groups)

    seq.extend = extend
    return a


@pytest.mark.parametrize('scheme', SCHEMES)
@pytest.mark.parametrize('n_drones,v0,seed', [(3, 0.0, 0), (8, 0.0, 1), (3, 0.5, 2),
                                              (8, 0.5, 3)])
def test_assimilation_equals_the_resolve(scheme, n_drones, v0, seed):
    grid = Grid()
    rng = np.random.default_rng(seed)
    truth, x_b = _field(grid.n, rng)
    cfg = AssimilationConfig(alpha=0.3, delta=0.014, v0=v0, scheme=scheme)
    a = Assimilation(x_b, grid.coords, n_drones, cfg, truth=truth)
    ref = _resolving(Assimilation(x_b, grid.coords, n_drones, cfg, truth=truth))
    for _ in range(2):  # reset starts afresh
        a.reset()
        ref.reset()
        for t, (cells, sensed) in enumerate(_flights(grid, n_drones, 25, rng)):
            ppm = truth[cells] + (np.sqrt(v0) * rng.standard_normal(n_drones) if v0 else 0.0)
            got, want = a.assimilate(t, cells, ppm, sensed), ref.assimilate(t, cells, ppm, sensed)
            scale = np.abs(want.x_a).max()
            assert_allclose(got.x_a, want.x_a, rtol=0, atol=TOL * scale)
            assert_allclose(got.variance, want.variance, rtol=0,
                            atol=TOL * (a.params.sigma(x_b) ** 2).max())
            for field in ('team_reward', 'r_minus', 'rewards'):
                assert_allclose(getattr(got, field), getattr(want, field), rtol=0,
                                atol=TOL * scale, err_msg=f'{field} at step {t}')
            np.testing.assert_array_equal(got.sensed, want.sensed)
            assert got.mae_analysis == pytest.approx(want.mae_analysis, rel=0, abs=TOL * scale)
    assert a._seq.refactored == 0


def test_assimilation_updates_without_refactoring(monkeypatch):
    """Per slot only the new cells' block is factored (at most one row per drone) and the
    O(n k^2) variance pass never runs: no re-solve from scratch."""
    grid = Grid()
    rng = np.random.default_rng(9)
    truth, x_b = _field(grid.n, rng)
    a = Assimilation(x_b, grid.coords, 8, AssimilationConfig(v0=0.5, scheme='gt_difference'),
                     truth=truth)
    sizes, linvs = [], []
    real_factor, real_sweep = seq_mod.factor, blue_mod._sweep

    def factor(C_oo, noise_base, jitter):
        sizes.append(C_oo.shape[0])
        return real_factor(C_oo, noise_base, jitter)

    def sweep(*args, **kw):
        linvs.append(args[5])
        return real_sweep(*args, **kw)

    def no_resolve(*args, **kw):
        raise AssertionError('re-solved from scratch')

    monkeypatch.setattr(seq_mod, 'factor', factor)
    monkeypatch.setattr(seq_mod, 'blue_analysis', no_resolve)
    monkeypatch.setattr(blue_mod, '_sweep', sweep)  # correlation._sweep as _analyse calls it
    for t, (cells, sensed) in enumerate(_flights(grid, 8, 30, rng)):
        a.assimilate(t, cells, truth[cells], sensed)
    assert a._blue.obs_cells.size > 30 and sizes and max(sizes) <= 8
    assert linvs and all(linv is None for linv in linvs)
