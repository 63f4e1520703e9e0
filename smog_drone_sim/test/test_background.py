import math

import numpy as np
import pytest

from smog_common.grid import Grid
from smog_drone_sim.background import (
    DEFAULT_DELTA,
    DENSE_MAX_N,
    PAPER_INITIAL_MAE,
    BackgroundParams,
    correlated_normal,
    correlation_matrix,
    initial_mae,
    make_background,
)
from smog_drone_sim.plume import fft07_surrogate

SC = fft07_surrogate()


def test_default_delta_gives_neighbour_correlation_about_half():
    p = BackgroundParams()
    assert (p.alpha, p.bias, p.K, p.floor) == (0.3, 'over', 1, 0.0)
    assert p.delta == DEFAULT_DELTA
    assert 0.4 <= math.exp(-p.delta * 50.0) <= 0.6
    assert 'bias=over' in p.describe() and 'delta=0.014' in p.describe()


def test_deterministic_for_seed():
    p = BackgroundParams()
    a = make_background(SC.truth, SC.grid.coords, p, 3)
    np.testing.assert_array_equal(a, make_background(SC.truth, SC.grid, p, 3))
    np.testing.assert_array_equal(a, make_background(SC.truth, SC.grid, p,
                                                     np.random.default_rng(3)))
    assert not np.array_equal(a, make_background(SC.truth, SC.grid, p, 4))


def test_common_random_numbers_across_alpha():
    lo = make_background(SC.truth, SC.grid, BackgroundParams(alpha=0.2), 5) - SC.truth
    hi = make_background(SC.truth, SC.grid, BackgroundParams(alpha=0.6), 5) - SC.truth
    np.testing.assert_allclose(hi, 3 * lo, rtol=1e-12, atol=1e-12)


def _errors(params, seeds, truth=SC.truth):
    return np.array([make_background(truth, SC.grid, params, s) - truth for s in seeds])


def test_unbiased_errors_have_std_alpha_value_and_exponential_correlation():
    # 'none', K = 1, alpha small enough that clipping at 0 never acts (z < -10).
    alpha, delta = 0.1, DEFAULT_DELTA
    e = _errors(BackgroundParams(alpha=alpha, bias='none'), range(3000))
    t = SC.truth
    hot = t > 0
    z = e[:, hot] / (alpha * t[hot])
    np.testing.assert_allclose(z.std(axis=0), 1.0, atol=0.08)  # 3000 draws: se 0.013
    assert abs(z.mean()) < 0.05
    np.testing.assert_array_equal(e[:, ~hot], 0.0)  # sigma = alpha * 0 with floor 0
    zf = np.zeros_like(e)
    zf[:, hot] = z
    zf = zf.reshape(-1, 10, 10)
    hmask = hot.reshape(10, 10)

    def lag_corr(di, dj):
        a = zf[:, :10 - di, :10 - dj]
        b = zf[:, di:, dj:]
        m = hmask[:10 - di, :10 - dj] & hmask[di:, dj:]
        return float((a[:, m] * b[:, m]).mean())

    for (di, dj), dist in [((0, 1), 50.0), ((1, 0), 50.0), ((1, 1), 50 * math.sqrt(2)),
                           ((0, 2), 100.0)]:
        assert lag_corr(di, dj) == pytest.approx(math.exp(-delta * dist), abs=0.03), (di, dj)


def test_over_under_none_signs():
    t = SC.truth
    hot = t > 0
    over = _errors(BackgroundParams(alpha=0.5, bias='over'), range(20))
    under = _errors(BackgroundParams(alpha=0.5, bias='under'), range(20))
    none = _errors(BackgroundParams(alpha=0.5, bias='none'), range(20))
    assert np.all(over >= 0) and np.all(over[:, hot] > 0)
    assert np.all(under <= 0) and np.all(t + under >= 0)
    assert (none[:, hot] > 0).mean() == pytest.approx(0.5, abs=0.1)
    # Same draws: 'under' mirrors 'over' where nothing is clipped.
    unclipped = t + under > 0
    np.testing.assert_allclose(under[unclipped], -over[unclipped])
    both = unclipped & (t + none > 0)
    np.testing.assert_allclose(np.abs(none)[both], over[both], rtol=1e-12, atol=1e-12)


def test_x_b_non_negative_even_for_large_alpha():
    for bias in ('none', 'under'):
        xb = np.array([make_background(SC.truth, SC.grid, BackgroundParams(alpha=2.0, bias=bias), s)
                       for s in range(10)])
        assert xb.min() == 0.0


def test_floor_perturbs_zero_cells():
    p = BackgroundParams(alpha=0.3, floor=0.5)
    xb = make_background(SC.truth, SC.grid, p, 0)
    zero = SC.truth == 0
    assert np.all(xb[zero] > 0)


def test_averaging_K_shrinks_unbiased_error_not_the_bias():
    hot = SC.truth > 0
    k1 = _errors(BackgroundParams(alpha=0.1, bias='none', K=1), range(1000))[:, hot]
    k4 = _errors(BackgroundParams(alpha=0.1, bias='none', K=4), range(1000))[:, hot]
    ratio = (k4 / (0.1 * SC.truth[hot])).std() / (k1 / (0.1 * SC.truth[hot])).std()
    assert ratio == pytest.approx(0.5, abs=0.05)
    o1 = _errors(BackgroundParams(alpha=0.1, K=1), range(1000)).mean()
    o4 = _errors(BackgroundParams(alpha=0.1, K=4), range(1000)).mean()
    assert o4 == pytest.approx(o1, rel=0.05)


def test_initial_mae_row_close_to_paper():
    # 20 seeds, default model. The expected MAE is sqrt(2/pi) alpha mean(x^t), linear in alpha;
    # the paper's row is not. Met: alpha 0.1/0.5/0.7 within 10 % of the paper; 0.3 (the
    # paper's outlier, 0.65 of its own trend) within our 5-95 % band over seeds.
    seeds = range(20)
    for alpha, paper in PAPER_INITIAL_MAE.items():
        m = initial_mae(SC.truth, SC.grid, BackgroundParams(alpha=alpha), seeds)
        expected = math.sqrt(2 / math.pi) * alpha * SC.truth.mean()
        assert m.mean() == pytest.approx(expected, abs=3 * m.std() / math.sqrt(len(m)))
        lo, hi = np.percentile(m, [5, 95])
        assert lo <= paper <= hi, alpha
        if alpha != 0.3:
            assert m.mean() == pytest.approx(paper, rel=0.10), alpha


def test_correlated_normal_dense_and_fft_agree_with_exact():
    g = Grid(6, 5, 50.0)
    w = correlation_matrix(g, DEFAULT_DELTA)
    for method in ('dense', 'fft'):
        z = correlated_normal(g, DEFAULT_DELTA, 20000, 1, method=method)
        emp = z.T @ z / z.shape[0]
        assert np.abs(emp - w).max() < 0.06, method


def test_fft_sampler_on_large_grid():
    g = Grid(70, 70, 50.0)
    assert g.n > DENSE_MAX_N
    z = correlated_normal(g, DEFAULT_DELTA, 6, 0).reshape(6, 70, 70)  # auto -> fft
    assert z.var() == pytest.approx(1.0, abs=0.06)
    for (di, dj), d in [((0, 1), 50.0), ((1, 0), 50.0), ((1, 1), 70.71), ((0, 3), 150.0)]:
        c = (z[:, :70 - di, :70 - dj] * z[:, di:, dj:]).mean()
        assert c == pytest.approx(math.exp(-DEFAULT_DELTA * d), abs=0.05), (di, dj)
    truth = np.full(g.n, 10.0)
    xb = make_background(truth, g, BackgroundParams(), 0)
    assert xb.shape == (g.n,) and np.all(xb >= truth)
    np.testing.assert_array_equal(xb, make_background(truth, g, BackgroundParams(), 0))


def test_large_point_set_needs_grid():
    xy = np.zeros((DENSE_MAX_N + 1, 2))
    with pytest.raises(ValueError, match='needs a Grid'):
        correlated_normal(xy, DEFAULT_DELTA, 1, 0)
    with pytest.raises(ValueError, match='limited to n <= 4000'):
        correlated_normal(Grid(70, 70), DEFAULT_DELTA, 1, 0, method='dense')


@pytest.mark.parametrize('kwargs', [{'alpha': -0.1}, {'delta': math.nan}, {'bias': 'up'},
                                    {'K': 0}, {'K': 1.5}, {'floor': -1.0}])
def test_params_validation(kwargs):
    with pytest.raises(ValueError):
        BackgroundParams(**kwargs)


def test_input_validation():
    with pytest.raises(ValueError, match='shape'):
        make_background(np.ones(99), SC.grid, BackgroundParams(), 0)
    with pytest.raises(ValueError, match='>= 0'):
        make_background(-np.ones(100), SC.grid, BackgroundParams(), 0)
    with pytest.raises(ValueError, match=r'\(n, 2\)'):
        make_background(np.ones(3), np.ones((3, 3)), BackgroundParams(), 0)
