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

Cost: one Cholesky of the k x k A, then one pass over the n x k correlation block C[:, o],
built chunk by chunk (memory O(chunk * k)), never all of it. On a regular grid (detected from
`coords`, see `_detect_grid`) exp(-delta d) between two cells depends only on their
(drow, dcol) offset, so one (2H-1) x (2W-1) table is computed once and every observed column
is a slice of it: no exp, no distance per element. There C[:, o] v is also a 2-D convolution
of the k-sparse image of v with that table, O(n log n) by FFT whatever k; a cost model picks
FFT or the chunked gather for x_a (and s). The variance diag(C[:, o] A^-1 C[o, :]) is a
quadratic form, O(n k^2): explicit L^-1 (once) and a triangular multiply per chunk.

Counterfactuals (difference rewards, paper eq. 6): the analysis with a group b of
observations removed comes from the same factorisation (block leave-one-out through the
blocks of A^-1):  x_a^{-b} = x_a - S C[:, o] u_b,  with u_b = A^-1[:, b] (A^-1_bb)^-1 w_b when
b removes whole cells; partly removed merged cells (a cell keeps some of its readings) are a
noise/mean change at that cell and are folded in with a Woodbury step, so the result equals
a re-solve on the reduced (re-merged) observation set. The mean of x_a^{-b}, all the reward
needs, costs O(k) per group once s = C[o, :] sigma is known (accumulated in the same pass).

Slot after slot, sequential.SequentialBlue updates this factorisation with each slot's new
readings instead of re-solving (same numbers to rounding).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy import fft as sfft
from scipy.linalg import LinAlgError, cho_solve, cholesky, solve_triangular
from scipy.linalg.blas import dtrmm

__all__ = ['BlueParams', 'BlueResult', 'blue_analysis', 'factor', 'newest_groups']

_MAX_JITTER = 1e-4
# Correlations below this are stored as 0: they are nothing next to diag(C) = 1, and their
# squares and products (variance pass) would land in float64 subnormals, which x86 handles
# ~100x slower (measured: 13 s instead of 1 s for the n = 1e6 variance).
_CORR_FLUSH = 1e-100


def _flush_small(a):
    """Zero entries below _CORR_FLUSH times their column's largest (same subnormal reason:
    L^-1 and A^-1 columns between far-apart observations hold ~1e-200 entries)."""
    if a.size:
        a[np.abs(a) < _CORR_FLUSH * np.abs(a).max(axis=0)] = 0.0
    return a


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


# ----------------------------------------------------------------------------- correlation
def _detect_grid(coords: np.ndarray):
    """(H, W, dy, dx) if coords are cell centres of a regular row-major grid, else None.

    Row-major means cell = row * W + col with x varying along a row (the project's grid
    convention). The check is strict (1e-9 of a spacing) so the grid path reproduces the
    distances of the point path to rounding.
    """
    n = coords.shape[0]
    x, y = coords[:, 0], coords[:, 1]
    if n == 1:
        return 1, 1, 1.0, 1.0
    scale = max(float(np.ptp(x)), float(np.ptp(y)))
    if scale == 0.0:
        return None
    new_row = np.abs(y - y[0]) > 1e-6 * scale
    width = int(np.argmax(new_row)) if new_row.any() else n
    if width == 0 or n % width:
        return None
    height = n // width
    dx = (x[width - 1] - x[0]) / (width - 1) if width > 1 else 0.0
    dy = (y[(height - 1) * width] - y[0]) / (height - 1) if height > 1 else 0.0
    if (width > 1 and dx == 0.0) or (height > 1 and dy == 0.0):
        return None
    tol = 1e-9 * max(abs(dx), abs(dy)) + 64 * np.finfo(float).eps * float(np.abs(coords).max())
    row, col = np.divmod(np.arange(n), width)
    if np.abs(x - (x[0] + col * dx)).max() > tol or np.abs(y - (y[0] + row * dy)).max() > tol:
        return None
    return height, width, abs(float(dy)), abs(float(dx))


_TABLE_CACHE: dict = {}


def _offset_table(height, width, dy, dx, delta):
    """Cache entry {'table': T, ...} with T[H-1+dr, W-1+dc] = exp(-delta sqrt((dr dy)^2 +
    (dc dx)^2)); one entry (the grid and delta rarely change between slots), which also
    holds the kernel's FFT once computed."""
    key = (height, width, dy, dx, delta)
    entry = _TABLE_CACHE.get(key)
    if entry is None:
        # exp only on one quadrant; the others are mirror images.
        quad = np.exp(-delta * np.hypot((np.arange(height) * dy)[:, None],
                                        (np.arange(width) * dx)[None, :]))
        quad[quad < _CORR_FLUSH] = 0.0
        half = np.concatenate([quad[:, :0:-1], quad], axis=1)
        table = np.concatenate([half[:0:-1], half], axis=0)
        table.setflags(write=False)
        entry = {'table': table}
        _TABLE_CACHE.clear()
        _TABLE_CACHE[key] = entry
    return entry


class _GridCorr:
    """Correlation on a regular grid: every column C[:, o_j] is a slice of one offset table,
    and C[:, o] v is a 2-D convolution of the k-sparse image of v with that table."""

    def __init__(self, grid, delta):
        self.height, self.width, dy, dx = grid
        self.n = self.height * self.width
        self._entry = _offset_table(self.height, self.width, dy, dx, delta)
        self.table = self._entry['table']
        # Linear (not circular) convolution needs >= 2H-1 x 2W-1 points.
        self.fft_shape = (sfft.next_fast_len(2 * self.height - 1, real=True),
                          sfft.next_fast_len(2 * self.width - 1, real=True))

    def fft_cheaper(self, k, p):
        """Cost model (calibrated on one core, AVX-512 Xeon): the chunked gather costs about
        n k (1.2 + 0.1 p) ns; the FFT path about 20 ns per FFT point per transform pair, with
        p + 1 pairs (p weight images and sigma)."""
        n_fft = self.fft_shape[0] * self.fft_shape[1]
        return 20.0 * n_fft * (p + 1) < self.n * k * (1.2 + 0.1 * p)

    def convolve(self, obs, wt, sigma):
        """P = wt C[o, :] (p, n) and, if sigma is given, s = C[o, :] sigma (k,), by FFT."""
        h, w = self.height, self.width
        fk = self._entry.get('fft')
        if fk is None:
            fk = sfft.rfft2(self.table, s=self.fft_shape)
            self._entry['fft'] = fk
        img = np.zeros((wt.shape[0], self.n))
        img[:, obs] = wt
        spec = sfft.rfft2(img.reshape(-1, h, w), s=self.fft_shape)
        spec *= fk
        full = sfft.irfft2(spec, s=self.fft_shape)
        P = full[:, h - 1:2 * h - 1, w - 1:2 * w - 1].reshape(wt.shape[0], self.n)
        s = None
        if sigma is not None:
            spec = sfft.rfft2(sigma.reshape(h, w), s=self.fft_shape)
            spec *= fk
            r, c = np.divmod(obs, w)
            s = sfft.irfft2(spec, s=self.fft_shape)[r + h - 1, c + w - 1]
        return P, s

    def oo(self, obs):
        r, c = np.divmod(obs, self.width)
        return self.table[r[:, None] - r[None, :] + self.height - 1,
                          c[:, None] - c[None, :] + self.width - 1]

    def tiles(self, k, chunk_elems):
        """Contiguous flat ranges [a, b): whole rows when a row fits the budget, else pieces
        of one row; each is (a, b, ra, rb, ca, cb)."""
        h, w = self.height, self.width
        per_tile = max(1, chunk_elems // max(k, 1))
        if w <= per_tile:
            step = per_tile // w
            for ra in range(0, h, step):
                rb = min(h, ra + step)
                yield ra * w, rb * w, ra, rb, 0, w
        else:
            for r in range(h):
                for ca in range(0, w, per_tile):
                    cb = min(w, ca + per_tile)
                    yield r * w + ca, r * w + cb, r, r + 1, ca, cb

    def block(self, obs, tile):
        """C[o, a:b] as a (k, b - a) array (a copy of k table slices, in one call)."""
        _, _, ra, rb, ca, cb = tile
        r, c = np.divmod(obs, self.width)
        windows = sliding_window_view(self.table, (rb - ra, cb - ca))
        return windows[ra - r + self.height - 1, ca - c + self.width - 1].reshape(
            obs.size, (rb - ra) * (cb - ca))

    def rows(self, obs):
        """C[o, :] (k, n)."""
        return self.block(obs, (0, self.n, 0, self.height, 0, self.width))


class _PointCorr:
    """Correlation between arbitrary points: exp(-delta d) computed per chunk."""

    def __init__(self, coords, delta):
        self.coords = coords
        self.delta = delta
        self.n = coords.shape[0]

    def _corr(self, p, q):
        d = np.hypot(p[:, 0, None] - q[None, :, 0], p[:, 1, None] - q[None, :, 1])
        np.exp(-self.delta * d, out=d)
        d[d < _CORR_FLUSH] = 0.0
        return d

    def oo(self, obs):
        return self._corr(self.coords[obs], self.coords[obs])

    def tiles(self, k, chunk_elems):
        step = max(1, chunk_elems // max(k, 1))
        for a in range(0, self.n, step):
            b = min(self.n, a + step)
            yield a, b

    def block(self, obs, tile):
        a, b = tile[0], tile[1]
        return self._corr(self.coords[obs], self.coords[a:b])

    def rows(self, obs):
        return self._corr(self.coords[obs], self.coords)


# ------------------------------------------------------------------------------- validation
def _as_float_vector(name, value, size=None):
    arr = np.asarray(value, dtype=float)
    if arr.ndim != 1:
        raise ValueError(f'{name} must be 1-D, got shape {arr.shape}')
    if size is not None and arr.shape[0] != size:
        raise ValueError(f'{name} must have length {size}, got {arr.shape[0]}')
    if not np.isfinite(arr).all():
        raise ValueError(f'{name} contains NaN or inf')
    return arr


def _as_index_vector(name, value, upper):
    arr = np.asarray(value)
    if arr.size == 0:
        return np.zeros(0, dtype=np.intp)
    if arr.ndim != 1:
        raise ValueError(f'{name} must be 1-D, got shape {arr.shape}')
    if arr.dtype.kind not in 'iu':
        raise ValueError(f'{name} must hold integers, got dtype {arr.dtype}')
    if arr.min() < 0 or arr.max() >= upper:
        raise ValueError(f'{name} out of range [0, {upper}): min {arr.min()}, max {arr.max()}')
    return arr.astype(np.intp, copy=False)


# ----------------------------------------------------------------------------------- result
class BlueResult:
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

    # ------------------------------------------------------------------ counterfactuals
    def _groups(self, groups) -> list:
        if isinstance(groups, np.ndarray) and groups.ndim == 1 and groups.dtype.kind in 'iu':
            raise ValueError('groups must be a sequence of index arrays (one per group), '
                             'not a single index array; wrap it in a list')
        out = [np.asarray(g) for g in groups]
        for i, g in enumerate(out):
            if g.size == 0:
                out[i] = np.zeros(0, dtype=np.intp)
            elif g.ndim != 1 or g.dtype.kind not in 'iu':
                _as_index_vector(f'groups[{i}]', g, self.m)  # raises the precise error
            elif g.size > 1 and np.unique(g).size != g.size:
                raise ValueError(f'groups[{i}] repeats an observation index')
        if out:  # one range check for all groups
            flat = np.concatenate(out)
            if flat.size and (flat.min() < 0 or flat.max() >= self.m):
                bad = next(i for i, g in enumerate(out)
                           if g.size and (g.min() < 0 or g.max() >= self.m))
                _as_index_vector(f'groups[{bad}]', out[bad], self.m)
        return out

    def _cf_weights(self, groups: list) -> np.ndarray:
        """U (k, G): x_a^{-b} = x_a - sigma * (C[:, o] U[:, b])."""
        k = self.obs_cells.size
        if groups and all(g.size == 1 for g in groups):
            return _flush_small(self._cf_weights_single(np.concatenate(groups)))
        U = np.zeros((k, len(groups)))
        touched = [np.unique(self._inverse[g], return_inverse=True, return_counts=True)
                   for g in groups]
        every = np.unique(np.concatenate([t[0] for t in touched] + [np.zeros(0, np.intp)]))
        if every.size == 0:
            return U
        # Only the columns of A^-1 that some group touches.
        eye = np.zeros((k, every.size))
        eye[every, np.arange(every.size)] = 1.0
        Z = cho_solve((self._chol, True), eye, check_finite=False)
        sigma_o = self.sigma[self.obs_cells]
        jitter = self.jitter_used
        for b, (g, (cells, local, removed)) in enumerate(zip(groups, touched)):
            if g.size == 0:
                continue
            left = self.obs_counts[cells] - removed
            gone, part = cells[left == 0], left > 0
            kept = cells[part]
            # Partly removed cell: new mean of what is left, and a larger noise v0 / left.
            y_removed = np.bincount(local, weights=self._y[g], minlength=cells.size)[part]
            ybar_new = (self.obs_counts[kept] * self._ybar[kept] - y_removed) / left[part]
            dd = (ybar_new - self._ybar[kept]) / sigma_o[kept]
            e = (np.maximum(self.params.noise_base(left[part], sigma_o[kept]), jitter)
                 - self._noise[kept])
            noisier = e > 0
            # Removing a cell = infinite noise there; a noise increase e is Woodbury with
            # 1/e. Both enter as (D + A^-1_UU) with D = 0 (removed) or 1/e (noisier).
            upd = np.concatenate([gone, kept[noisier]])
            d_upd = np.concatenate([np.zeros(gone.size), 1.0 / e[noisier]])
            zu = Z[:, np.searchsorted(every, upd)]
            shift = Z[:, np.searchsorted(every, kept)] @ dd  # A^-1 (change of d)
            if upd.size:
                small = zu[upd] + np.diag(d_upd)
                t = np.linalg.solve(small, self._w[upd] + shift[upd])
                U[:, b] = zu @ t - shift
            else:
                U[:, b] = -shift
        return _flush_small(U)

    def _cf_weights_single(self, g) -> np.ndarray:
        """Vectorised _cf_weights for groups of one observation each (the usual case: one
        new reading per drone per slot); same algebra with |U| <= 1."""
        j = self._inverse[g]
        cols, where = np.unique(j, return_inverse=True)
        eye = np.zeros((self.obs_cells.size, cols.size))
        eye[cols, np.arange(cols.size)] = 1.0
        z = cho_solve((self._chol, True), eye, check_finite=False)[:, where]  # A^-1[:, j]
        zjj = z[j, np.arange(j.size)]
        count = self.obs_counts[j]
        left = count - 1
        sigma_j = self.sigma[self.obs_cells[j]]
        # Partly removed cell: mean of what is left; its noise rises to v0 / left.
        safe = np.maximum(left, 1)
        dd = np.where(left > 0, (count * self._ybar[j] - self._y[g]) / safe - self._ybar[j],
                      0.0) / sigma_j
        e = np.where(left > 0, np.maximum(self.params.noise_base(safe, sigma_j),
                                          self.jitter_used) - self._noise[j], np.inf)
        # Removed cell (e = inf): t = w_j / A^-1_jj; noisier cell: t = (w_j + dd A^-1_jj) /
        # (1/e + A^-1_jj); unchanged noise (e = 0): t = 0.
        with np.errstate(divide='ignore'):
            inv_e = np.where(e > 0, 1.0 / e, np.inf)
        t = np.where(e > 0, (self._w[j] + dd * zjj) / (inv_e + zjj), 0.0)
        return z * (t - dd)[None, :]

    def counterfactual_means(self, groups: Sequence) -> np.ndarray:
        """mean(x_a^{-b}) for each group b, O(k) per group after the analysis."""
        groups = self._groups(groups)
        if self.obs_cells.size == 0:
            return np.full(len(groups), self.mean)
        U = self._cf_weights(groups)
        return self.x_a.mean() - (self._s @ U) / self.n

    def counterfactuals(self, groups: Sequence | None = None) -> np.ndarray:
        """(G, n) analyses with each group of observation indices removed.

        groups=None returns those computed by blue_analysis(groups=...) in the analysis pass;
        other groups cost one more pass over the correlation block (all groups together).
        """
        if groups is None:
            if self._cf is None:
                raise ValueError('no groups were given to blue_analysis; pass groups here')
            return self._cf
        groups = self._groups(groups)
        if self._cf is not None and len(groups) == len(self._cf_groups) and all(
                np.array_equal(a, b) for a, b in zip(groups, self._cf_groups)):
            return self._cf
        if self.obs_cells.size == 0:
            return np.tile(self.x_a, (len(groups), 1))
        U = self._cf_weights(groups)
        P, _, _ = _sweep(self._corr, self.obs_cells, self.sigma, U, False, None,
                         self.params.chunk_elems, self.method)
        return _minus(self.x_a, self.sigma, P)


# ------------------------------------------------------------------------------------ core
def _minus(x_a, sigma, P):
    """x_a - sigma * P row by row, in P's memory (P is (G, n) and no longer needed)."""
    P *= -sigma
    P += x_a
    return P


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


def _sweep(corr, obs, sigma, weights, want_s, linv, chunk_elems, method='auto'):
    """P = weights^T C[o, :] (p, n), s = C[o, :] sigma (k,) and q = diag(C[:, o] A^-1 C[o, :])
    (n,), each only if asked (weights / want_s / linv). P and s by FFT on a grid when the
    cost model (or method='fft') says so; otherwise, and always for q, one pass over the
    n x k block in chunks, q as ||L^-1 c||^2 (triangular multiply, in place)."""
    n, k = sigma.shape[0], obs.size
    wt = None if weights is None else np.ascontiguousarray(weights.T)
    p = 0 if wt is None else wt.shape[0]
    P, s, q = None, None, None
    if isinstance(corr, _GridCorr) and (p or want_s) and (
            method == 'fft' or (method == 'auto' and corr.fft_cheaper(k, p))):
        P, s = corr.convolve(obs, wt if p else np.zeros((0, k)), sigma if want_s else None)
        P = P if p else None
        wt, want_s = None, False
        if linv is None:
            return P, s, q
    if wt is not None:
        P = np.empty((p, n))
    if want_s:
        s = np.zeros(k)
    if linv is not None:
        q = np.empty(n)
    for tile in corr.tiles(k, chunk_elems):
        a, b = tile[0], tile[1]
        Ct = corr.block(obs, tile)  # (k, b - a), C-contiguous
        if wt is not None:
            P[:, a:b] = wt @ Ct  # (p, k) @ (k, chunk): faster than chunk-major for small p
        if want_s:
            s += Ct @ sigma[a:b]
        if linv is not None:
            X = dtrmm(1.0, linv, Ct.T, side=1, lower=1, trans_a=1, overwrite_b=1)
            q[a:b] = np.einsum('ij,ij->i', X, X)
    return P, s, q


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
    if params is None:
        extra = {}
        if sigma_floor is not None:
            extra['sigma_floor'] = sigma_floor
        if jitter is not None:
            extra['jitter'] = jitter
        if chunk_elems is not None:
            extra['chunk_elems'] = chunk_elems
        params = BlueParams(alpha=alpha, delta=delta, v0=v0, **extra)
    elif not isinstance(params, BlueParams):
        raise ValueError(f'params must be a BlueParams, got {type(params).__name__}')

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
