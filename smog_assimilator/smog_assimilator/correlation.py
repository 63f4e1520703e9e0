"""The BLUE's background correlation C = exp(-delta D) as operators: never the n x n matrix.

BLUE (blue.py) needs C[o, o] (the k observed cells), C[:, o] v (analysis, counterfactuals) and
diag(C[:, o] A^-1 C[o, :]) (variance), here from one pass over the n x k block C[:, o]
(`_sweep`), built chunk by chunk (memory O(chunk * k)), never all of it. On a regular grid
(detected from `coords`, see `_detect_grid`) exp(-delta d) between two cells depends only on
their (drow, dcol) offset, so one (2H-1) x (2W-1) table is computed once and every observed
column is a slice of it: no exp, no distance per element (`_GridCorr`). There C[:, o] v is
also a 2-D convolution of the k-sparse image of v with that table, O(n log n) by FFT whatever
k; a cost model picks FFT or the chunked gather for x_a (and s). The variance
diag(C[:, o] A^-1 C[o, :]) is a quadratic form, O(n k^2): explicit L^-1 (once) and a
triangular multiply per chunk. Arbitrary points: `_PointCorr`, exp(-delta d) per chunk.
"""

from __future__ import annotations

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy import fft as sfft
from scipy.linalg.blas import dtrmm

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
