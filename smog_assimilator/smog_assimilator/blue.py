"""BLUE data assimilation without ever forming the n x n background covariance B.

Paper (navigating-the-smog, sec. II.B and IV):

    x_a = x_b + K (y - H x_b),         K = B H^T (H B H^T + R)^-1,
    B_ij = exp(-delta d_ij) sigma_i sigma_j,   R = v0 I,
    sigma_i = max(alpha |x_b_i|, sigma_floor)  (alpha: simulation-error slope).

The floor is ours (the paper has sigma = alpha x_b): without it a cell whose background is
0 would have zero spread, could never be corrected, and an observation there would make
H B H^T singular. It is in the units of x_b (ppm).

Normalised space. With S = diag(sigma) and C = exp(-delta D) (the correlation), B = S C S and,
for the k distinct observed cells o,

    K (y - H x_b)    = S C[:, o] w,        w = A^-1 d,     d = (ybar - x_b[o]) / sigma[o],
    diag(B - K H B)  = sigma^2 (1 - diag(C[:, o] A^-1 C[o, :])),
    A                = C[o, o] + diag(max(v0 / (count sigma[o]^2), jitter)).

Repeated readings of one cell are merged into their mean with variance v0 / count: with
R = v0 I that is exact (the mean is a sufficient statistic), and it keeps A non-singular
when v0 = 0. The normalised noise is floored at `jitter` (relative, since diag(C) = 1), which
only matters for v0 = 0 or v0 tiny against sigma^2; if the Cholesky still fails the jitter is
raised by 100x steps (up to 1e-4) and the value used is reported in `BlueResult.jitter_used`.

Cost: one Cholesky of the k x k A, then one pass over the n x k correlation block C[:, o]
(correlation.py: chunk by chunk, or by FFT on a regular grid), never all of it.

Counterfactuals (difference rewards, paper eq. 6), the analyses with a group of observations
removed, come from the same factorisation (counterfactual.py).

Slot after slot, sequential.SequentialBlue updates this factorisation with each slot's new
readings instead of re-solving (same numbers to rounding).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.linalg import LinAlgError, cho_solve, cholesky, solve_triangular

from .correlation import _detect_grid, _flush_small, _GridCorr, _PointCorr, _sweep
from .counterfactual import Counterfactuals, _minus
from .validation import _as_float_vector, _as_index_vector

__all__ = ['BlueParams', 'BlueResult', 'blue_analysis', 'factor', 'newest_groups']

_MAX_JITTER = 1e-4


@dataclass(frozen=True)
class BlueParams:
    """BLUE parameters, named as in the paper.

    alpha: slope of the background-error std on the background value (sigma = alpha x_b).
    delta: correlation decay per metre, w_ij = exp(-delta d_ij).
    v0: observation-error variance (R = v0 I), in units of x_b squared; 0 is the paper's case.
    sigma_floor: lower bound on sigma (units of x_b), so zero-background cells keep a spread.
    jitter: floor on the normalised noise v0 / (count sigma^2) so A stays positive definite.
    chunk_elems: size of one n x k correlation chunk in float64 elements (memory knob).
    """

    alpha: float
    delta: float
    v0: float = 0.0
    sigma_floor: float = 1e-3
    jitter: float = 1e-10
    chunk_elems: int = 1 << 20

    def __post_init__(self):
        for name in ('alpha', 'delta', 'v0', 'sigma_floor', 'jitter'):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Real):
                raise ValueError(f'{name} must be a real number, got {value!r}')
            if not math.isfinite(value):
                raise ValueError(f'{name} must be finite, got {value!r}')
            if value < 0:
                raise ValueError(f'{name} must be >= 0, got {value!r}')
            object.__setattr__(self, name, float(value))
        if not self.sigma_floor > 0:
            raise ValueError('sigma_floor must be > 0 (a zero spread makes A singular), '
                             f'got {self.sigma_floor!r}')
        if self.jitter > _MAX_JITTER:
            raise ValueError(f'jitter must be <= {_MAX_JITTER}, got {self.jitter!r}')
        if (isinstance(self.chunk_elems, bool) or not isinstance(self.chunk_elems, numbers.Integral)
                or self.chunk_elems < 1):
            raise ValueError(f'chunk_elems must be a positive integer, got {self.chunk_elems!r}')
        object.__setattr__(self, 'chunk_elems', int(self.chunk_elems))

    def sigma(self, x_b: np.ndarray) -> np.ndarray:
        """Background-error std per cell: max(alpha |x_b|, sigma_floor)."""
        return np.maximum(self.alpha * np.abs(x_b), self.sigma_floor)

    def noise_base(self, counts: np.ndarray, sigma_o: np.ndarray) -> np.ndarray:
        """Normalised noise of merged cells before the jitter floor: v0 / (count sigma_o^2)."""
        return self.v0 / (counts * sigma_o ** 2)


class BlueResult(Counterfactuals):
    """Output of `blue_analysis`.

    x_a: analysis (n,). variance: diag(B - K H B) (n,), computed on first access unless
    blue_analysis(compute_variance=True). obs_cells / obs_counts: the merged observations.
    counterfactuals(groups) / counterfactual_means(groups): analyses (and their means) with
    each group of observation indices removed, from the same factorisation.
    """

    def __init__(self, *, params, method, x_a, sigma, corr, obs_cells, obs_counts, obs_inverse, y,
                 ybar, noise, chol, w, s, jitter_used, grid):
        self.params = params
        self.method = method
        self.x_a = x_a
        self.sigma = sigma
        self.obs_cells = obs_cells
        self.obs_counts = obs_counts
        self.jitter_used = jitter_used
        self.grid = grid
        self._corr = corr
        self._inverse = obs_inverse
        self._y = y
        self._ybar = ybar
        self._noise = noise
        self._chol = chol
        self._w = w
        self._s = s
        self._variance = None
        self._q = None
        self._cf_groups = None
        self._cf = None

    @property
    def n(self) -> int:
        return self.x_a.shape[0]

    @property
    def m(self) -> int:
        return self._y.shape[0]

    @property
    def mean(self) -> float:
        return float(self.x_a.mean())

    @property
    def variance(self) -> np.ndarray:
        if self._variance is None:
            _, _, q = _sweep(self._corr, self.obs_cells, self.sigma, None, False, self._linv(),
                             self.params.chunk_elems)
            self._set_variance(q)
        return self._variance

    def _set_variance(self, q):
        """q = diag(C[:, o] A^-1 C[o, :]); kept unclipped for sequential updates."""
        self._q = q
        # 1 - q can dip below 0 by rounding at observed cells when v0 = 0: clip.
        self._variance = self.sigma ** 2 * np.clip(1.0 - q, 0.0, None)

    def _linv(self):
        # Explicit L^-1 (k^3/3, once): a triangular multiply per chunk runs about 2x faster
        # than a triangular solve per chunk.
        linv = solve_triangular(self._chol, np.eye(self._chol.shape[0]), lower=True,
                                check_finite=False)
        return np.asfortranarray(_flush_small(linv))


# ------------------------------------------------------------------------------------ core
def _analyse(res, x_b, groups, linv=None, want_s=True, extra=None):
    """Fill res.x_a (and s, q, the groups' counterfactual maps) from its factorisation (chol,
    w) in one _sweep. extra: more (k, p) weight columns for the same pass; returns their
    rows extra^T C[o, :] (p, n), or None."""
    weights = [_flush_small(res._w[:, None].copy())]
    if groups is not None:
        res._cf_groups = res._groups(groups)
        weights.append(res._cf_weights(res._cf_groups))
    head = sum(wt.shape[1] for wt in weights)
    if extra is not None:
        weights.append(extra)
    P, s, q = _sweep(res._corr, res.obs_cells, res.sigma, np.column_stack(weights), want_s,
                     linv, res.params.chunk_elems, res.method)
    res.x_a = x_b + res.sigma * P[0]
    if want_s:
        res._s = s
    if q is not None:
        res._set_variance(q)
    if groups is not None:
        res._cf = _minus(res.x_a, res.sigma, P[1:head])
    return None if extra is None else P[head:]


def _merge(inverse, y, k):
    """Merged observations: (count, mean reading) per distinct cell."""
    counts = np.bincount(inverse, minlength=k)
    return counts, np.bincount(inverse, weights=y, minlength=k) / np.maximum(counts, 1)

def factor(C_oo: np.ndarray, noise_base: np.ndarray, jitter: float):
    """Cholesky of A = C[o, o] + diag(max(noise_base, jitter)) in normalised space, raising
    the jitter by 100x steps (up to 1e-4) while A is not numerically positive definite.

    noise_base: v0 / (count sigma_o^2) per merged observed cell. Returns (L, noise, jitter
    used). The one factorisation of H B H^T + R in smog (BLUE and greedy variance).
    """
    jit = jitter
    while True:
        noise = np.maximum(noise_base, jit)
        try:
            return cholesky(C_oo + np.diag(noise), lower=True, check_finite=False), noise, jit
        except LinAlgError:
            if jit >= _MAX_JITTER:
                raise LinAlgError('BLUE: H B H^T + R is not positive definite even with '
                                  f'jitter {jit:g} (coincident observation points?)') from None
            jit = min(max(jit * 100.0, 1e-12), _MAX_JITTER)


def _params(params, alpha, delta, v0, sigma_floor, jitter, chunk_elems) -> BlueParams:
    """blue_analysis's BlueParams: `params` as given, else one of the other arguments (those
    given; the rest BlueParams's defaults)."""
    if params is None:
        extra = {}
        if sigma_floor is not None:
            extra['sigma_floor'] = sigma_floor
        if jitter is not None:
            extra['jitter'] = jitter
        if chunk_elems is not None:
            extra['chunk_elems'] = chunk_elems
        return BlueParams(alpha=alpha, delta=delta, v0=v0, **extra)
    if not isinstance(params, BlueParams):
        raise ValueError(f'params must be a BlueParams, got {type(params).__name__}')
    return params


def blue_analysis(x_b, cells, y, coords, alpha, delta, v0=0.0, *,
                  params: BlueParams | None = None, sigma_floor: float | None = None,
                  jitter: float | None = None,
                  groups: Sequence | None = None, compute_variance: bool = False,
                  use_grid: bool | None = None, chunk_elems: int | None = None,
                  method: str = 'auto') -> BlueResult:
    """BLUE analysis x_a = x_b + K (y - H x_b) for point observations of grid cells.

    x_b: background (n,). cells: observed cell index per observation (m,), repeats allowed.
    y: readings (m,). coords: cell centres (n, 2) in metres. alpha, delta, v0: as the paper.
    params: a BlueParams to use instead of alpha/delta/v0 (they are then ignored).
    groups: observation-index groups whose removal is wanted (difference rewards); their
    counterfactual analyses are computed in the same pass, see BlueResult.counterfactuals().
    compute_variance: compute diag(B - K H B) in the same pass instead of on first access.
    use_grid: None detects a regular grid from coords; False forces the point path; True
    requires a grid.
    method: 'auto' (cost model), 'fft' or 'gather': how C[:, o] v is formed on a grid (the
    variance always uses the chunked gather). Same numbers to rounding either way.
    """
    if method not in ('auto', 'fft', 'gather'):
        raise ValueError(f"method must be 'auto', 'fft' or 'gather', got {method!r}")
    params = _params(params, alpha, delta, v0, sigma_floor, jitter, chunk_elems)
    x_b = _as_float_vector('x_b', x_b)
    n = x_b.shape[0]
    if n == 0:
        raise ValueError('x_b is empty')
    coords = np.asarray(coords, dtype=float)
    if coords.shape != (n, 2):
        raise ValueError(f'coords must have shape ({n}, 2), got {coords.shape}')
    if not np.isfinite(coords).all():
        raise ValueError('coords contains NaN or inf')
    cells = _as_index_vector('cells', cells, n)
    y = _as_float_vector('y', y, cells.shape[0])

    grid = None if use_grid is False else _detect_grid(coords)
    if use_grid and grid is None:
        raise ValueError('use_grid=True but coords are not a regular row-major grid')
    corr = _GridCorr(grid, params.delta) if grid is not None else _PointCorr(coords, params.delta)
    sigma = params.sigma(x_b)

    # Merge repeated cells: mean reading, noise v0 / count.
    obs, inverse = np.unique(cells, return_inverse=True)
    counts, ybar = _merge(inverse, y, obs.size)
    common = dict(params=params, method=method, sigma=sigma, corr=corr, obs_cells=obs,
                  obs_counts=counts, obs_inverse=inverse, y=y, ybar=ybar, grid=grid)
    if obs.size == 0:
        res = BlueResult(x_a=x_b.copy(), noise=np.zeros(0), chol=np.zeros((0, 0)),
                         w=np.zeros(0), s=np.zeros(0), jitter_used=params.jitter, **common)
        res._set_variance(np.zeros(n))
        if groups is not None:
            res._cf_groups = res._groups(groups)
            res._cf = np.tile(res.x_a, (len(res._cf_groups), 1))
        return res

    sigma_o = sigma[obs]
    chol, noise, jit = factor(corr.oo(obs), params.noise_base(counts, sigma_o), params.jitter)
    d = (ybar - x_b[obs]) / sigma_o
    w = cho_solve((chol, True), d, check_finite=False)
    res = BlueResult(x_a=None, noise=noise, chol=chol, w=w, s=None, jitter_used=jit, **common)
    _analyse(res, x_b, groups, linv=res._linv() if compute_variance else None)
    return res


def newest_groups(drone_ids, steps, drones: Sequence | None = None, step=None) -> list:
    """Difference-reward groups: for each drone, the indices of its newest observation(s).

    drone_ids, steps: per observation (m,). Newest = at `step` if given (a drone that did not
    sense at that step, e.g. landed, gets an empty group: its counterfactual is x_a itself),
    else at that drone's own latest step. drones: the drones wanted, in order (default: the
    sorted unique drone_ids)."""
    drone_ids = np.asarray(drone_ids)
    steps = np.asarray(steps)
    if drone_ids.shape != steps.shape or drone_ids.ndim != 1:
        raise ValueError('drone_ids and steps must be 1-D of the same length')
    if drones is None:
        drones = np.unique(drone_ids)
    out = []
    for drone in drones:
        mine = np.flatnonzero(drone_ids == drone)
        if mine.size:
            mine = mine[steps[mine] == (steps[mine].max() if step is None else step)]
        out.append(mine)
    return out
