"""BLUE engine against the dense textbook formula, sklearn's GP posterior and brute-force
re-solves. Dense references build B (n x n) on purpose; the engine must never need it."""

import zlib

import numpy as np
import pytest
from numpy.testing import assert_allclose

from smog_assimilator import correlation
from smog_assimilator.blue import BlueParams, BlueResult, blue_analysis, newest_groups

FLOOR = BlueParams(alpha=1.0, delta=1.0).sigma_floor


def grid_coords(height, width, dx=50.0, dy=50.0, origin=(0.0, 0.0)):
    row, col = np.divmod(np.arange(height * width), width)
    return np.column_stack([origin[0] + (col + 0.5) * dx, origin[1] + (row + 0.5) * dy])


def dense_blue(x_b, cells, y, coords, alpha, delta, v0, floor=FLOOR):
    """x_a = x_b + K (y - H x_b), K = B H^T (H B H^T + R)^-1, variance diag(B - K H B)."""
    sigma = np.maximum(alpha * np.abs(x_b), floor)
    d = np.hypot(coords[:, None, 0] - coords[None, :, 0], coords[:, None, 1] - coords[None, :, 1])
    B = np.exp(-delta * d) * sigma[:, None] * sigma[None, :]
    m, n = len(cells), len(x_b)
    H = np.zeros((m, n))
    H[np.arange(m), cells] = 1.0
    K = B @ H.T @ np.linalg.inv(H @ B @ H.T + v0 * np.eye(m))
    return x_b + K @ (y - H @ x_b), np.diag(B - K @ H @ B)


def problem(rng, n, m, coords, repeats=True, x_scale=100.0):
    x_b = rng.uniform(0.0, x_scale, n)
    x_b[rng.random(n) < 0.05] = 0.0  # zero-background cells exercise sigma_floor
    cells = rng.integers(0, n, m) if repeats else rng.choice(n, m, replace=False)
    y = x_b[cells] * rng.uniform(0.5, 1.5, m) + rng.normal(0.0, 1.0, m)
    return x_b, cells, y


def close(actual, expected, rtol=1e-8):
    scale = np.abs(expected).max()
    assert_allclose(actual, expected, rtol=rtol, atol=rtol * scale)


CASES = [
    # (n shape, grid?, m, alpha, delta, v0, repeats)
    ((1, 1), True, 1, 0.3, 0.015, 0.5, False),
    ((10, 10), True, 30, 0.3, 0.015, 2.0, True),
    ((10, 10), True, 12, 0.7, 0.005, 0.0, False),
    ((30, 30), True, 120, 0.1, 0.02, 1.0, True),
    ((50, 50), True, 150, 0.5, 0.01, 0.3, True),
    ((50, 50), True, 60, 0.3, 0.015, 0.0, False),
    ((25, 40), True, 80, 0.3, 0.003, 4.0, True),
    (100, False, 30, 0.3, 0.015, 2.0, True),
    (900, False, 100, 0.5, 0.002, 0.7, True),
    (2500, False, 150, 0.3, 0.01, 1.5, True),
    (400, False, 40, 0.3, 0.01, 0.0, False),
]


@pytest.mark.parametrize('shape,grid,m,alpha,delta,v0,repeats', CASES)
def test_matches_dense_formula(shape, grid, m, alpha, delta, v0, repeats):
    rng = np.random.default_rng(zlib.crc32(repr((shape, m, v0)).encode()))
    if grid:
        coords = grid_coords(*shape)
        n = shape[0] * shape[1]
    else:
        n = shape
        coords = rng.uniform(0.0, 3000.0, (n, 2))
    x_b, cells, y = problem(rng, n, m, coords, repeats)
    x_ref, var_ref = dense_blue(x_b, cells, y, coords, alpha, delta, v0)
    methods = ('gather', 'fft') if grid else ('auto',)
    for method in methods:
        res = blue_analysis(x_b, cells, y, coords, alpha, delta, v0, method=method)
        assert (res.grid is not None) == grid
        # v0 = 0: the engine's 1e-10 relative jitter moves the answer by ~1e-10 here.
        close(res.x_a, x_ref, 1e-8)
        close(res.variance, np.clip(var_ref, 0.0, None), 1e-8)
        assert (res.variance >= 0).all()


def test_grid_path_equals_point_path_anisotropic_offset_grid():
    # Anisotropic spacing (the paper's 450 m x 475 m area) and UTM-sized coordinates.
    rng = np.random.default_rng(3)
    coords = grid_coords(20, 30, dx=45.0, dy=47.5, origin=(4.2e5, 5.1e6))
    n = coords.shape[0]
    x_b, cells, y = problem(rng, n, 70, coords)
    res_grid = blue_analysis(x_b, cells, y, coords, 0.3, 0.015, 1.0, compute_variance=True)
    res_pts = blue_analysis(x_b, cells, y, coords, 0.3, 0.015, 1.0, use_grid=False)
    assert res_grid.grid == (20, 30, pytest.approx(47.5), pytest.approx(45.0))
    assert res_pts.grid is None
    close(res_grid.x_a, res_pts.x_a, 1e-10)
    close(res_grid.variance, res_pts.variance, 1e-10)
    x_ref, var_ref = dense_blue(x_b, cells, y, coords, 0.3, 0.015, 1.0)
    close(res_grid.x_a, x_ref)
    close(res_grid.variance, var_ref)


def test_grid_detection():
    coords = grid_coords(7, 9)
    assert correlation._detect_grid(coords) == (7, 9, 50.0, 50.0)
    assert correlation._detect_grid(coords[::-1].copy()) == (7, 9, 50.0, 50.0)  # both axes flipped
    perm = np.random.default_rng(0).permutation(len(coords))
    assert correlation._detect_grid(coords[perm]) is None
    col_major = coords.reshape(7, 9, 2).transpose(1, 0, 2).reshape(-1, 2)
    assert correlation._detect_grid(col_major) is None
    jittered = coords.copy()
    jittered[5, 0] += 1e-3
    assert correlation._detect_grid(jittered) is None
    assert correlation._detect_grid(np.zeros((4, 2))) is None


def test_memory_stays_far_below_dense_b():
    """n = 250000 (a dense B would be 500 GB): the whole product stays within ~100 MB."""
    import tracemalloc
    rng = np.random.default_rng(12)
    coords = grid_coords(500, 500)
    n = coords.shape[0]
    x_b, cells, y = problem(rng, n, 60, coords, repeats=False)
    groups = [[i] for i in range(50, 60)]
    tracemalloc.start()
    try:
        res = blue_analysis(x_b, cells, y, coords, 0.3, 0.015, groups=groups,
                            compute_variance=True)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 150 * 2**20, f'peak {peak / 2**20:.0f} MiB'
    # Spot-check a few cells against the dense formula restricted to them.
    sigma = res.sigma
    probe = rng.choice(n, 5, replace=False)
    def corr(a, b):
        diff = coords[a][:, None, :] - coords[b][None, :, :]
        return np.exp(-0.015 * np.hypot(diff[..., 0], diff[..., 1]))
    S = corr(cells, cells) * np.outer(sigma[cells], sigma[cells])
    S[np.diag_indices_from(S)] += 1e-10 * sigma[cells] ** 2
    Bpo = corr(probe, cells) * np.outer(sigma[probe], sigma[cells])
    K = np.linalg.solve(S, Bpo.T).T
    close(res.x_a[probe], x_b[probe] + K @ (y - x_b[cells]), 1e-8)
    close(res.variance[probe], sigma[probe] ** 2 - np.einsum('ij,ij->i', K, Bpo), 1e-8)


def test_small_chunks_and_row_split_tiles_give_the_same_answer():
    rng = np.random.default_rng(4)
    coords = grid_coords(12, 40)
    x_b, cells, y = problem(rng, coords.shape[0], 25, coords)
    ref = blue_analysis(x_b, cells, y, coords, 0.3, 0.015, 1.0, compute_variance=True)
    # chunk_elems < W * k forces tiles that are pieces of one row.
    for chunk in (7, 25 * 13, 25 * 40 * 3):
        for use_grid in (None, False):
            res = blue_analysis(x_b, cells, y, coords, 0.3, 0.015, 1.0, chunk_elems=chunk,
                                method='gather', use_grid=use_grid, compute_variance=True)
            close(res.x_a, ref.x_a, 1e-12)
            close(res.variance, ref.variance, 1e-12)


def test_matches_sklearn_gaussian_process():
    sklearn_gp = pytest.importorskip('sklearn.gaussian_process')
    kernels = pytest.importorskip('sklearn.gaussian_process.kernels')
    rng = np.random.default_rng(5)
    alpha, delta, v0 = 0.3, 0.012, 0.8
    for coords in (grid_coords(30, 30), rng.uniform(0.0, 2000.0, (600, 2))):
        x_b, cells, y = problem(rng, coords.shape[0], 80, coords, repeats=True)
        sigma = np.maximum(alpha * np.abs(x_b), FLOOR)
        # Same estimator: z = (x - x_b) / sigma is a GP with correlation exp(-delta d) and
        # per-sample noise v0 / sigma^2 (duplicates left unmerged on the sklearn side).
        kernel = kernels.ConstantKernel(1.0, constant_value_bounds='fixed') * kernels.Matern(
            length_scale=1.0 / delta, length_scale_bounds='fixed', nu=0.5)
        gp = sklearn_gp.GaussianProcessRegressor(kernel, alpha=v0 / sigma[cells] ** 2,
                                                 optimizer=None, normalize_y=False)
        gp.fit(coords[cells], (y - x_b[cells]) / sigma[cells])
        z_mean, z_std = gp.predict(coords, return_std=True)
        res = blue_analysis(x_b, cells, y, coords, alpha, delta, v0)
        close(res.x_a, x_b + sigma * z_mean, 1e-8)
        close(res.variance, sigma ** 2 * z_std ** 2, 1e-7)


def test_repeated_cells_with_v0_zero_are_merged():
    rng = np.random.default_rng(6)
    coords = grid_coords(10, 10)
    x_b = rng.uniform(1.0, 50.0, 100)
    cells = np.array([3, 3, 3, 17, 42, 42, 99])
    y = np.array([10.0, 12.0, 14.0, 5.0, 30.0, 31.0, 2.0])
    res = blue_analysis(x_b, cells, y, coords, 0.3, 0.015, 0.0)  # no LinAlgError
    merged = blue_analysis(x_b, [3, 17, 42, 99], [12.0, 5.0, 30.5, 2.0], coords, 0.3, 0.015)
    close(res.x_a, merged.x_a, 1e-12)
    close(res.variance, merged.variance, 1e-12)
    # v0 = 0: the analysis interpolates the (merged) readings, with ~zero variance there.
    assert_allclose(res.x_a[[3, 17, 42, 99]], [12.0, 5.0, 30.5, 2.0], rtol=1e-6)
    assert res.variance[[3, 17, 42, 99]].max() < 1e-6 * res.variance.max()
    assert_allclose(res.obs_counts, [3, 1, 2, 1])


def test_no_observations():
    coords = grid_coords(4, 5)
    x_b = np.linspace(0.0, 10.0, 20)
    res = blue_analysis(x_b, [], [], coords, 0.3, 0.015)
    assert_allclose(res.x_a, x_b)
    assert res.x_a is not x_b
    assert_allclose(res.variance, np.maximum(0.3 * x_b, FLOOR) ** 2)
    assert_allclose(res.counterfactuals([[], []]), [x_b, x_b])
    assert_allclose(res.counterfactual_means([[]]), [x_b.mean()])
    res = blue_analysis(x_b, np.zeros(0, int), np.zeros(0), coords, 0.3, 0.015, groups=[[]])
    assert_allclose(res.counterfactuals(), [x_b])


def test_variance_is_lazy_and_cached():
    rng = np.random.default_rng(7)
    coords = grid_coords(8, 8)
    x_b, cells, y = problem(rng, 64, 10, coords)
    res = blue_analysis(x_b, cells, y, coords, 0.3, 0.015, 1.0)
    assert isinstance(res, BlueResult)
    assert res._variance is None
    first = res.variance
    assert res.variance is first
    eager = blue_analysis(x_b, cells, y, coords, 0.3, 0.015, 1.0, compute_variance=True)
    assert eager._variance is not None
    close(eager.variance, first, 1e-13)


def brute_force(x_b, cells, y, coords, alpha, delta, v0, group):
    keep = np.setdiff1d(np.arange(len(cells)), np.asarray(group, dtype=int))
    return blue_analysis(x_b, cells[keep], y[keep], coords, alpha, delta, v0).x_a


@pytest.mark.parametrize('v0', [1.3, 0.0])
@pytest.mark.parametrize('where', ['gather', 'fft', 'points'])
def test_counterfactuals_equal_brute_force_re_solves(v0, where):
    rng = np.random.default_rng(8)
    coords = grid_coords(15, 20) if where != 'points' else rng.uniform(0, 1500, (300, 2))
    n = coords.shape[0]
    x_b = rng.uniform(1.0, 80.0, n)
    # Distinct cells plus planned repeats: cell 7 read 3 times, cell 40 twice.
    cells = np.concatenate([rng.choice(np.arange(50, n), 30, replace=False), [7, 7, 7, 40, 40]])
    y = x_b[cells] * rng.uniform(0.6, 1.4, cells.size)
    m = cells.size
    groups = [
        [0],                 # one reading of a cell read once: the cell goes
        [30],                # one of the three readings of cell 7: mean and noise change
        [33, 34],            # both readings of cell 40: the cell goes
        [1, 2, 31],          # two whole cells and one reading of cell 7
        [30, 31, 32, 5],     # all of cell 7 and another cell
        [],                  # nothing removed: x_a itself
        list(range(m)),      # everything removed: x_b
    ]
    singles = [[0], [30], [33], [12]]  # the vectorised one-reading-per-group path
    method = 'auto' if where == 'points' else where
    for gs in (groups, singles):
        res = blue_analysis(x_b, cells, y, coords, 0.3, 0.01, v0, groups=gs, method=method)
        cf_same_pass = res.counterfactuals()
        plain = blue_analysis(x_b, cells, y, coords, 0.3, 0.01, v0, method=method)
        cf_later = plain.counterfactuals([np.asarray(g, dtype=np.int64) for g in gs])
        means = res.counterfactual_means(gs)
        for b, g in enumerate(gs):
            ref = brute_force(x_b, cells, y, coords, 0.3, 0.01, v0, g)
            rtol = 1e-8
            close(cf_same_pass[b], ref, rtol)
            close(cf_later[b], ref, rtol)
            assert means[b] == pytest.approx(ref.mean(), rel=rtol, abs=rtol * np.abs(ref).max())


def test_counterfactual_edge_groups():
    rng = np.random.default_rng(9)
    coords = grid_coords(10, 10)
    x_b, cells, y = problem(rng, 100, 12, coords, repeats=False)
    res = blue_analysis(x_b, cells, y, coords, 0.3, 0.015, 0.5, groups=[[], list(range(12))])
    close(res.counterfactuals()[0], res.x_a, 1e-14)
    close(res.counterfactuals()[1], x_b, 1e-10)
    with pytest.raises(ValueError, match='no groups'):
        blue_analysis(x_b, cells, y, coords, 0.3, 0.015).counterfactuals()


def test_bad_groups_rejected():
    coords = grid_coords(5, 5)
    x_b = np.ones(25)
    res = blue_analysis(x_b, [1, 2, 3], [1.0, 2.0, 3.0], coords, 0.3, 0.015, 0.1)
    with pytest.raises(ValueError, match='out of range'):
        res.counterfactual_means([[3]])
    with pytest.raises(ValueError, match='repeats'):
        res.counterfactual_means([[1, 1]])
    with pytest.raises(ValueError, match='sequence of index arrays'):
        res.counterfactual_means(np.array([0, 1]))
    with pytest.raises(ValueError, match='integers'):
        res.counterfactual_means([[0.5]])


def test_cholesky_jitter_escalates_for_coincident_points():
    coords = np.array([[0.0, 0.0], [0.0, 0.0], [100.0, 0.0], [250.0, 30.0]])
    x_b = np.array([10.0, 10.0, 20.0, 5.0])
    res = blue_analysis(x_b, [0, 1], [12.0, 12.0], coords, 0.3, 0.01, 0.0, jitter=0.0)
    assert res.grid is None
    assert res.jitter_used > 0.0
    assert_allclose(res.x_a[:2], 12.0, rtol=1e-4)


def test_newest_groups():
    drone = np.array([0, 1, 2, 0, 1, 0, 1])
    step = np.array([0, 0, 0, 1, 1, 2, 2])
    groups = newest_groups(drone, step)
    assert [g.tolist() for g in groups] == [[5], [6], [2]]
    groups = newest_groups(drone, step, drones=[1, 3])
    assert [g.tolist() for g in groups] == [[6], []]
    # Drone 2 landed after step 0: nothing of it is dropped at step 2.
    groups = newest_groups(drone, step, drones=[0, 1, 2], step=2)
    assert [g.tolist() for g in groups] == [[5], [6], []]
    with pytest.raises(ValueError):
        newest_groups(drone, step[:-1])


GOOD = dict(x_b=np.ones(4), cells=np.array([0, 2]), y=np.array([1.0, 2.0]),
            coords=grid_coords(2, 2), alpha=0.3, delta=0.015, v0=0.1)


@pytest.mark.parametrize('change,match', [
    (dict(x_b=np.array([1.0, np.nan, 1.0, 1.0])), 'x_b contains NaN'),
    (dict(x_b=np.ones((2, 2))), 'x_b must be 1-D'),
    (dict(x_b=np.ones(0), coords=np.zeros((0, 2)), cells=[], y=[]), 'empty'),
    (dict(y=np.array([1.0, np.inf])), 'y contains NaN or inf'),
    (dict(y=np.array([1.0])), 'y must have length 2'),
    (dict(cells=np.array([0, 4])), r'out of range \[0, 4\)'),
    (dict(cells=np.array([-1, 0])), 'out of range'),
    (dict(cells=np.array([0.0, 1.0])), 'integers'),
    (dict(cells=np.array([[0, 1]])), 'cells must be 1-D'),
    (dict(coords=np.zeros((4, 3))), r'coords must have shape \(4, 2\)'),
    (dict(coords=np.full((4, 2), np.nan)), 'coords contains NaN'),
    (dict(v0=-1.0), 'v0 must be >= 0'),
    (dict(alpha=-0.1), 'alpha must be >= 0'),
    (dict(delta=-0.01), 'delta must be >= 0'),
    (dict(delta=float('nan')), 'delta must be finite'),
    (dict(alpha='0.3'), 'alpha must be a real number'),
])
def test_bad_inputs_rejected(change, match):
    kwargs = {**GOOD, **change}
    with pytest.raises(ValueError, match=match):
        blue_analysis(**kwargs)


def test_bad_options_rejected():
    with pytest.raises(ValueError, match='sigma_floor must be > 0'):
        blue_analysis(**GOOD, sigma_floor=0.0)
    with pytest.raises(ValueError, match='method'):
        blue_analysis(**GOOD, method='dense')
    with pytest.raises(ValueError, match='not a regular'):
        blue_analysis(**{**GOOD, 'coords': np.array([[0, 0], [1, 5], [3, 2], [9, 9.0]])},
                      use_grid=True)
    with pytest.raises(ValueError, match='jitter'):
        BlueParams(0.3, 0.015, jitter=0.5)


def test_params_object_and_floor():
    coords = grid_coords(3, 3)
    x_b = np.array([0.0, 1, 2, 3, 4, 5, 6, 7, 8])
    params = BlueParams(alpha=0.5, delta=0.01, v0=0.2, sigma_floor=0.25)
    res = blue_analysis(x_b, [0], [1.0], coords, None, None, params=params)
    assert res.params is params
    assert isinstance(BlueParams(alpha=1, delta=0).alpha, float)
    assert_allclose(res.sigma, np.maximum(0.5 * x_b, 0.25))
    # The zero-background cell is observed and moves towards the reading.
    assert 0.0 < res.x_a[0] < 1.0
    with pytest.raises(AttributeError):
        params.alpha = 1.0  # frozen
