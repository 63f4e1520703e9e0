"""Background x_b: the simulated (dispersion-model) map the drones correct (paper IV, V.A).

The paper draws simulations from the truth with errors of standard deviation alpha * value,
correlated as w_ij = exp(-delta d_ij), and averages several of them. It says the errors are
zero-mean, yet its DA reward (eq. 4) assumes the simulation *overestimates*. We therefore
support three bias modes and default to the one the reward assumes:

Each of the K simulations k has correlated Gaussian errors eps_k ~ N(0, B),
B_ij = sigma_i sigma_j exp(-delta d_ij), sigma_i = max(alpha * x^t_i, floor), and

- 'over'  (default): sim_k = x^t + |eps_k|   -- every simulation overestimates;
- 'under':           sim_k = x^t - |eps_k|   -- every simulation underestimates;
- 'none':            sim_k = x^t + eps_k     -- unbiased, as the paper's text says;

x_b = max(mean_k sim_k, 0), so concentrations stay non-negative ('over' is never clipped).
Folding keeps the per-cell error magnitude of the paper's model (E|eps| = sqrt(2/pi) sigma,
RMS sigma) and the spatial structure of its sign-free part, while making the sign certain.
In 'over'/'under' the expected MAE(x_b, x^t) = sqrt(2/pi) alpha mean(x^t) whatever K is:
averaging only shrinks the random part around that bias. In 'none' it shrinks the whole error
by sqrt(K).

delta is not given by the paper. The default 0.014 /m gives neighbours 50 m apart a
correlation exp(-0.7) = 0.50 (the middle of the 0.4-0.6 the design asks for); correlation
length 1/delta = 71 m, i.e. errors are coherent over about a cell and a half.
"""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.linalg import cholesky

from smog_common.grid import Grid
from smog_common.mission import BIAS_MODES, DEFAULT_DELTA, MissionConfig

__all__ = [
    'BackgroundParams', 'BIAS_MODES', 'DEFAULT_DELTA', 'DENSE_MAX_N', 'PAPER_INITIAL_MAE',
    'correlation_matrix', 'correlated_normal', 'background_errors', 'make_background',
    'initial_mae',
]

# Dense Cholesky of the n x n correlation up to here (4000^2 doubles = 128 MB, ~1 s);
# above it the regular-grid FFT (circulant embedding) sampler is used.
DENSE_MAX_N = 4000
# Paper Table II, row "Initial mean simulation error" (ppm), keyed by alpha.
PAPER_INITIAL_MAE = {0.1: 1.111, 0.3: 2.154, 0.5: 5.077, 0.7: 8.072}
_M = MissionConfig()   # the mission's defaults


@dataclass(frozen=True)
class BackgroundParams:
    """Simulation-error model of x_b (paper IV): see the module docstring.

    alpha: error std per unit of concentration (the paper's simulation-quality coefficient).
    delta: correlation decay (1/m), w_ij = exp(-delta d_ij).
    bias: 'over' (default, what the DA reward assumes), 'under' or 'none'.
    K: number of simulations averaged into x_b. 1 by default: with the surrogate's mean of
       14 ppm it reproduces the paper's alpha = 0.1 entry in every mode, and it keeps 'none'
       as erroneous as 'over'/'under' so the modes differ only by sign (calibration report in
       scenarios/README.md).
    floor: minimum error std (ppm), sigma_i = max(alpha x^t_i, floor). 0 as in the paper,
       where zero-concentration cells are simulated exactly.
    """

    alpha: float = _M.alpha
    delta: float = _M.delta
    bias: str = _M.bias
    K: int = _M.K
    floor: float = 0.0

    def __post_init__(self):
        for name in ('alpha', 'delta', 'floor'):
            v = getattr(self, name)
            if (isinstance(v, bool) or not isinstance(v, numbers.Real)
                    or not math.isfinite(v) or v < 0):
                raise ValueError(f'BackgroundParams.{name} must be a finite number >= 0, got {v!r}')
            object.__setattr__(self, name, float(v))
        if self.bias not in BIAS_MODES:
            raise ValueError(f'BackgroundParams.bias must be one of {BIAS_MODES}, '
                             f'got {self.bias!r}')
        if isinstance(self.K, bool) or not isinstance(self.K, numbers.Integral) or self.K < 1:
            raise ValueError(f'BackgroundParams.K must be an integer >= 1, got {self.K!r}')
        object.__setattr__(self, 'K', int(self.K))

    def describe(self) -> str:
        """One line for every result: alpha, delta, bias, K, floor."""
        return (f'alpha={self.alpha:g} delta={self.delta:g}/m bias={self.bias} '
                f'K={self.K} floor={self.floor:g}ppm')


def _as_points(coords):
    if isinstance(coords, Grid):
        return coords.coords
    xy = np.asarray(coords, dtype=np.float64)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise ValueError(f'coords must be (n, 2) [x, y] metres or a Grid, got shape {xy.shape}')
    if not np.all(np.isfinite(xy)):
        raise ValueError('coords must be finite')
    return xy


def correlation_matrix(coords, delta: float) -> np.ndarray:
    """Dense w_ij = exp(-delta d_ij) (n x n); for small n (tests, reference)."""
    xy = _as_points(coords)
    d = np.hypot(xy[:, None, 0] - xy[None, :, 0], xy[:, None, 1] - xy[None, :, 1])
    return np.exp(-delta * d)


@lru_cache(maxsize=4)
def _cholesky_cached(xy_bytes: bytes, n: int, delta: float) -> np.ndarray:
    # Env resets redraw x_b on the same grid many times; the factor is the expensive part.
    xy = np.frombuffer(xy_bytes, dtype=np.float64).reshape(n, 2)
    w = correlation_matrix(xy, delta)
    # exp(-delta d) is strictly positive definite for distinct points; the jitter only
    # covers round-off (and duplicated points, which then get near-identical errors).
    w[np.diag_indices(n)] += 1e-10
    lower = cholesky(w, lower=True, check_finite=False)
    lower.setflags(write=False)
    return lower


@lru_cache(maxsize=4)
def _circulant_sqrt_eigs(height: int, width: int, resolution: float, delta: float) -> np.ndarray:
    """sqrt of the eigenvalues of exp(-delta d) embedded on a torus (Dietrich & Newsam 1997)."""
    # The torus must be at least twice the grid; pad further while the embedding is not
    # non-negative definite (the exponential in 2-D needs padding when 1/delta is not small
    # compared to the grid). Negative eigenvalues holding < 1e-6 of the trace are clipped:
    # that changes the covariance by less than that, far below sampling noise.
    pad = 0
    for _ in range(8):
        p, q = 2 * (height + pad), 2 * (width + pad)
        i = np.minimum(np.arange(p), p - np.arange(p))[:, None]
        j = np.minimum(np.arange(q), q - np.arange(q))[None, :]
        base = np.exp(-delta * resolution * np.hypot(i, j))
        lam = np.fft.fft2(base).real
        if -lam[lam < 0].sum() <= 1e-6 * lam.sum():
            out = np.sqrt(np.maximum(lam, 0.0) / (p * q))
            out.setflags(write=False)
            return out
        pad = max(2 * pad, 8)
    raise ValueError(f'circulant embedding of exp(-{delta} d) failed on a {height} x {width} grid '
                     f'even with {pad // 2} cells of padding: the correlation length 1/delta is '
                     f'too long for this grid; increase delta')


def correlated_normal(coords, delta: float, size: int, rng, method: str = 'auto') -> np.ndarray:
    """(size, n) standard normal draws with correlation exp(-delta d_ij).

    method 'dense' (Cholesky, any point set, n <= DENSE_MAX_N), 'fft' (circulant embedding,
    needs a Grid, any size) or 'auto' (dense up to DENSE_MAX_N, fft above).
    """
    rng = np.random.default_rng(rng)
    n = coords.n if isinstance(coords, Grid) else _as_points(coords).shape[0]
    if method == 'auto':
        method = 'dense' if n <= DENSE_MAX_N else 'fft'
    if method == 'dense':
        if n > DENSE_MAX_N:
            raise ValueError(f'dense background sampling is limited to n <= {DENSE_MAX_N} points, '
                             f'got {n}; pass the Grid to use the FFT sampler')
        xy = np.ascontiguousarray(_as_points(coords))
        lower = _cholesky_cached(xy.tobytes(), n, float(delta))
        return rng.standard_normal((size, n)) @ lower.T
    if method == 'fft':
        if not isinstance(coords, Grid):
            raise ValueError(f'{n} points: the FFT sampler needs a Grid (regular grid), '
                             f'not a coordinate array')
        g = coords
        sq = _circulant_sqrt_eigs(g.height, g.width, g.resolution, float(delta))
        out = np.empty((size, n))
        # One complex FFT yields two independent fields (real and imaginary parts).
        for k in range(0, size, 2):
            z = rng.standard_normal(sq.shape) + 1j * rng.standard_normal(sq.shape)
            f = np.fft.fft2(sq * z)[:g.height, :g.width]
            out[k] = f.real.ravel()
            if k + 1 < size:
                out[k + 1] = f.imag.ravel()
        return out
    raise ValueError(f"method must be 'auto', 'dense' or 'fft', got {method!r}")


def _check_truth(truth, n):
    t = np.asarray(truth, dtype=np.float64)
    if t.shape != (n,):
        raise ValueError(f'truth must have shape ({n},) matching coords, got {t.shape}')
    if not np.all(np.isfinite(t)) or np.any(t < 0):
        raise ValueError('truth must be finite and >= 0 ppm')
    return t


def background_errors(truth, coords, params: BackgroundParams, seed=None) -> np.ndarray:
    """(K, n) raw errors eps_k = sigma * z_k of the K simulations, before bias folding."""
    n = coords.n if isinstance(coords, Grid) else _as_points(coords).shape[0]
    t = _check_truth(truth, n)
    sigma = np.maximum(params.alpha * t, params.floor)
    return sigma * correlated_normal(coords, params.delta, params.K, seed)


def make_background(truth, coords, params: BackgroundParams = BackgroundParams(),
                    seed=None) -> np.ndarray:
    """x_b (n,) for truth x^t on coords ((n, 2) metres or a Grid), deterministic for a seed.

    seed: int, SeedSequence, Generator or None. The same seed gives the same draws z_k for
    any alpha/bias/floor, so sweeps over alpha use common random numbers.
    """
    eps = background_errors(truth, coords, params, seed)
    t = np.asarray(truth, dtype=np.float64)
    if params.bias == 'over':
        return t + np.abs(eps).mean(axis=0)
    if params.bias == 'under':
        return np.maximum(t - np.abs(eps).mean(axis=0), 0.0)
    return np.maximum(t + eps.mean(axis=0), 0.0)


def initial_mae(truth, coords, params: BackgroundParams, seeds) -> np.ndarray:
    """MAE(x_b, x^t) for each seed: the paper's "initial mean simulation error"."""
    t = np.asarray(truth, dtype=np.float64)
    return np.array([np.abs(make_background(t, coords, params, s) - t).mean() for s in seeds])
