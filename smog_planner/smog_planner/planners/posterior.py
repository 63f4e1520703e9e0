"""The greedy planners' BLUE posterior on a grid, without the n x n matrix.

Notation as in smog_assimilator.blue: C = exp(-delta D) the correlation, S = diag(sigma),
s = sigma^2 (n,), Pn = S^-1 P S^-1 the posterior in normalised space. The greedy score of a
reading at cell c with normalised noise e_c = max(v0 / s_c, jitter) is (GreedyVariance)

    g_c = r_c / (max(d_c, 0) + e_c),   r_c = sum_i s_i Pn_ic^2,   d_c = Pn_cc.

Method. With readings l = 1..m at cells c_l with noises e_l (H, R = diag(e)), A = H C H^T + R
= L L^T and U = L^-1 H C (m x n), Pn = C - U^T U. A reading appends one row of L and of U:

    L[m, :m] = a = U[:, c],   p = sqrt(max(d_c, 0) + e),   u = Pn[:, c] / p,
    Pn[:, c] = C[:, c] - U^T a.

For a cell's first reading that is the row blue.factor's Cholesky of C[o, o] + E would add.
blue merges a cell's readings (noise v0 / count, floored at the jitter); a repeat whose
merged noise drops from e_old to e_new is the reading of noise 1 / (1 / e_new - 1 / e_old)
(v0 / s_c while the floor is not reached, no row once it is). The planners' own picks in a
slot are plain readings of noise e_c, d_c clipped at 0 as the dense greedy clipped it.

r and d are kept for every cell, updated per reading (Pn' = Pn - u u^T):

    r' = r - 2 u * (Pn (s u)) + u^2 (u . s u),   d' = d - u^2,
    Pn (s u) = C (s u) - U^T b,   b = U (s u) = (B[:, c] - G a) / p,

with B (m x n) the rows' convolutions C (s u_l) and G = U S U^T (m x m). On a grid C is
translation invariant, so C (s u) is one FFT convolution (correlation._GridCorr), and r before
any reading, (C o C) s, one with exp(-2 delta d).

At a read cell that update loses everything: there Pn[:, c] is O(e) (1e-10 when v0 = 0)
while the terms are O(1). Since H C e_c = A e_l - e_l e_l for a reading l at c,

    Pn[:, c] = e_l U^T y,   y = L^-1 e_l,   so   r_c = e_l^2 y^T G y,   d_c = e_l (1 - e_l |y|^2),

free of that cancellation; y gains one entry per reading, -(a . y) / p, and y^T G y and
|y|^2 are updated with it (O(m) per read cell). A repeat reading at c takes its column from
the same form, e_l U^T y, rather than C[:, c] - U^T a.

Rounding. r is a running sum, so it keeps ~eps per reading of the largest terms it ever
held: where sigma spans orders of magnitude (a plume over a zero background, sigma at its
floor) and the plume has been read, r at a background cell is ~1e-9 of those terms and
gains() is good to ~1e-6 of itself only (the dense posterior, a sum of squares, to ~1e-15).
gain_errors() bounds that rounding (measured: the errors stay under 0.15 of the bound), and
exact_gains(cells) sums r_c as squares of the formed column, one pass over U per cell; the
planners decide between the cells that the bound leaves close that way (GreedyVariance).

Cost: per reading two passes over U (U^T a or U^T y, and U^T b: O(m n)), one FFT
convolution (O(n log n); on grids so small that blue's cost model prefers it, a product
with C itself) and O(m k) for the k read cells; memory 2 m n + 2 m^2 floats (U, B, G, Y),
never n^2.

Rows are a pure function of the sequence of (cell, noise) keys: `_sync` keeps the longest
common prefix with the rows held (from a checkpoint) and appends the rest, so the picks of
a slot that the next slot reads are not computed again, and every caller asking for one
sequence gets the same numbers, whatever it asked before.
"""
from __future__ import annotations

import math

import numpy as np

from smog_assimilator.blue import _MAX_JITTER, BlueParams, factor
from smog_assimilator.correlation import _GridCorr
from smog_common.grid import Grid

__all__ = ['GridPosterior', 'POSTERIOR_MAX_BYTES', 'merged_keys']

# U, B, G and Y together; a mission that needs more is refused (8 drones x 100 readings on
# a 100 x 100 grid hold 0.18 GB, the arrays grown to 1024 rows).
POSTERIOR_MAX_BYTES = 2 << 30
_EPS = np.finfo(np.float64).eps
_SAFETY = 8.0  # on gain_errors' estimate


class NotPositiveDefinite(Exception):
    """A reading's pivot d_c + e is not > 0: the merged factor needs more jitter."""


def merged_keys(cells: np.ndarray, s: np.ndarray, v0: float, jitter: float):
    """The rows for readings `cells` (in order, repeats included) merged as blue.py merges
    them: a cell read `count` times has noise max(v0 / (count s), jitter). A repeat that
    changes nothing (the floor reached) gets no row. Returns the rows' cells and noises and
    which readings have a row."""
    cells = np.asarray(cells, dtype=np.int64)
    order = np.argsort(cells, kind='stable')
    start = np.r_[0, np.flatnonzero(np.diff(cells[order])) + 1] if cells.size else order
    before = np.empty(cells.size, np.int64)  # earlier readings of the same cell
    before[order] = np.arange(cells.size) - np.repeat(start, np.diff(np.r_[start, cells.size]))
    sc = s[cells]
    with np.errstate(divide='ignore', invalid='ignore'):
        e_new = np.maximum(v0 / ((before + 1) * sc), jitter)
        e_old = np.where(before > 0, np.maximum(v0 / (before * sc), jitter), np.inf)
        # While unfloored the precision added, 1/e_new - 1/e_old, is s / v0: written as a
        # pick's noise, so that a pick and the reading it becomes share one key.
        extra = np.where(v0 / ((before + 1) * sc) >= jitter, np.maximum(v0 / sc, jitter),
                         e_old * e_new / (e_old - e_new))
    keep = (before == 0) | (e_new < e_old)
    return cells[keep], np.where(before > 0, extra, e_new)[keep], keep


class GridPosterior:
    """Pn = C - U^T U on `grid` for BLUE parameters `params` and background spread sigma
    (module doc): the greedy scores after a sequence of readings, one reading at a time.

    observe(cells, n_readings): hold the rows of readings `cells` merged as blue.py merges
    them (the first n_readings are the slot's, which later calls extend); pick(c): one more
    reading at c (a drone's pick within a slot); gains(), gain_errors(), exact_gains(cells):
    the scores now, their rounding bound, and exact ones at a few cells.
    """

    def __init__(self, grid: Grid, params: BlueParams, sigma: np.ndarray,
                 max_bytes: int = POSTERIOR_MAX_BYTES):
        geometry = (grid.height, grid.width, grid.resolution, grid.resolution)
        self.grid, self.params, self.max_bytes = grid, params, int(max_bytes)
        self.sigma = np.array(sigma, np.float64)
        self.s = self.sigma ** 2
        n = grid.n
        self._all = np.arange(n)
        self._full = (0, n, 0, grid.height, 0, grid.width)  # the whole grid as one tile
        self._corr = _GridCorr(geometry, params.delta)
        # Tiny grids: C itself, where blue's cost model prefers the product to the FFT.
        self._dense = (None if self._corr.fft_cheaper(n, 1)
                       else self._corr.block(self._all, self._full))
        squared = _GridCorr(geometry, 2.0 * params.delta)
        self._r0 = (squared.convolve(self._all, self.s[None], None)[0][0]
                    if self._dense is None else (self._dense * self._dense) @ self.s)
        self._start(params.jitter)

    def _start(self, jitter: float) -> None:
        """No readings, with this jitter (the floor of every normalised noise)."""
        n = self.grid.n
        self.jitter = float(jitter)
        self.noise = np.maximum(self.params.v0 / self.s, self.jitter)
        self.r, self.d = self._r0.copy(), np.ones(n)
        self.m, self._cap = 0, 0
        self._U = self._B = np.zeros((0, n))
        self._G = self._Y = np.zeros((0, 0))
        self._cells, self._e = np.zeros(0, np.int64), np.zeros(0)  # the rows' keys
        # Read cells, in order of their first reading l: y^T G y, |y|^2 and e_l.
        self._read = np.full(n, -1, np.int64)
        self._rc, self._el = np.zeros(0, np.int64), np.zeros(0)
        self._q, self._t = np.zeros(0), np.zeros(0)
        self._base = 0
        self._snaps = {0: self._state()}

    # ------------------------------------------------------------------------- public
    def gains(self) -> np.ndarray:
        """(n,) g_c: the drop of the total posterior variance sum_i s_i Pn_ii from one more
        reading at c (noise e_c), given the readings held."""
        return self.r / (np.clip(self.d, 0.0, None) + self.noise)

    def gain_errors(self) -> np.ndarray:
        """(n,) a bound on the rounding in gains() (module doc), ~eps per reading of the
        largest terms r held: at a cell not read r before any reading, r0 = (C o C) s; at
        a read cell those of G = U S U^T and B, up to max(r0) where r_c / e_l^2 is ~s_c."""
        big = self._r0.copy()
        rc = self._rc
        big[rc] = np.abs(self.r[rc]) * (self._r0.max() / self.s[rc])
        bound = _SAFETY * _EPS * (self.m + 1) * (big + np.abs(self.r))
        return bound / (np.clip(self.d, 0.0, None) + self.noise)

    def exact_gains(self, cells) -> np.ndarray:
        """g at `cells` with r_c = sum_i s_i Pn_ic^2 summed as squares of the formed column
        (C[:, c] - U^T U[:, c], or e_l U^T y at a read cell): one pass over U per cell, and
        as accurate as the dense posterior (~1e-15, ~1e-3 at its read cells)."""
        cells = np.asarray(cells, np.int64)
        U, j = self._U[:self.m], self._read[cells]
        new = j < 0
        col = np.empty((cells.size, self.grid.n))
        if new.any():
            col[new] = np.stack([self._column(c) for c in cells[new]]) - U[:, cells[new]].T @ U
        if (~new).any():
            col[~new] = self._el[j[~new], None] * (self._Y[:self.m, j[~new]].T @ U)
        return (col * col) @ self.s / (np.clip(self.d[cells], 0.0, None) + self.noise[cells])

    def observe(self, cells, n_readings: int) -> None:
        """Hold the rows of readings `cells` (in order, repeats included), merged as blue
        merges them; the first n_readings are a slot's (`_sync`). Where the merged factor
        is not positive definite the jitter is raised as blue.factor raises it."""
        cells = np.asarray(cells, np.int64)
        while True:
            keys, noise, keep = merged_keys(cells, self.s, self.params.v0, self.jitter)
            try:
                return self._sync(keys, noise, int(keep[:n_readings].sum()))
            except NotPositiveDefinite:
                obs, counts = np.unique(cells, return_counts=True)
                jit = factor(self._corr.oo(obs), self.params.v0 / (counts * self.s[obs]),
                             self.jitter)[2]
                self._start(jit if jit > self.jitter else min(100.0 * self.jitter, _MAX_JITTER))

    def pick(self, c: int) -> None:
        """One more reading at c of noise e_c, d_c clipped at 0."""
        self._append(int(c), float(self.noise[c]))

    # -------------------------------------------------------------------------- rows
    def _sync(self, cells, noise, base: int) -> None:
        """Hold the rows of keys (cells, noise), computing only those past the longest
        common prefix with the rows held. The first `base` keys are a slot's readings, which
        later calls extend: checkpoints are kept from there on (a slot's picks and extra
        cells); a call that departs from the rows before that starts from no rows."""
        k = min(self.m, cells.size)
        same = (self._cells[:k] == cells[:k]) & (self._e[:k] == noise[:k])  # rows < m only
        t = k if same.all() else int(np.argmin(same))
        if t < self._base:
            t, self._base = 0, 0
        if t < self.m:
            self._restore(t)
        self._base = max(self._base, min(base, cells.size))
        for j in range(t, cells.size):
            self._append(int(cells[j]), float(noise[j]), strict=True)
        self._snaps = {p: v for p, v in self._snaps.items() if p >= self._base or p == 0}

    def _append(self, c: int, e: float, strict: bool = False) -> None:
        """One reading at cell c of normalised noise e (module doc). strict: refuse a pivot
        d_c + e <= 0 (NotPositiveDefinite), where blue.factor raises the jitter."""
        m, k = self.m, self._rc.size
        self._reserve(m + 1)
        U, B, G, Y = self._U[:m], self._B[:m], self._G[:m, :m], self._Y[:m, :k]
        dc = float(self.d[c])
        if strict and not dc + e > 0.0:
            raise NotPositiveDefinite(c)
        piv = max(dc, 0.0) + e
        p = math.sqrt(piv)
        a = U[:, c].copy()
        j = int(self._read[c])
        # Two vector-matrix products: one pass over U each, faster than one (n x m) x (m x 2)
        # product in OpenBLAS (measured 3.0 against 5.7 ms at m = 400, n = 10^4).
        if j < 0:   # Pn[:, c] = C[:, c] - U^T a
            b = (B[:, c] - G @ a) / p
            col = self._column(c) - a @ U
        else:       # a read cell: Pn[:, c] = e_l U^T y
            y, el = Y[:, j], float(self._el[j])
            b = (el / p) * (G @ y)
            col = el * (y @ U)
        u = col / p
        su = self.s * u
        Csu = self._conv(su)
        us = float(u @ su)
        Psu = Csu - b @ U
        self.r -= u * (2.0 * Psu - u * us)
        self.d -= u * u
        # y' = [y; eta]: y^T G y and |y|^2 of every read cell gain the new row's terms.
        ay, by = a @ Y, b @ Y
        eta = -ay / p
        self._q = self._q + eta * (2.0 * by + eta * us)
        self._t = self._t + eta * eta
        self._Y[m, :k] = eta
        if j < 0:   # c is read from now on: y = e_m / p
            self._Y[:m, k] = 0.0
            self._Y[m, k] = 1.0 / p
            self._read[c] = k
            self._rc = np.append(self._rc, c)
            self._q = np.append(self._q, us / piv)
            self._t = np.append(self._t, 1.0 / piv)
            self._el = np.append(self._el, e)
        self._U[m], self._B[m] = u, Csu
        self._G[m, :m] = self._G[:m, m] = b
        self._G[m, m] = us
        self._cells[m], self._e[m] = c, e
        self.m = m + 1
        self._set_read()
        if self.m >= self._base:
            self._snaps[self.m] = self._state()

    def _set_read(self) -> None:
        rc, el = self._rc, self._el
        self.r[rc] = el * el * self._q
        self.d[rc] = el * (1.0 - el * self._t)

    def _column(self, c: int) -> np.ndarray:
        """C[:, c] (n,)."""
        if self._dense is not None:
            return self._dense[c]
        return self._corr.block(np.array([c]), self._full)[0]

    def _conv(self, x: np.ndarray) -> np.ndarray:
        """C x (n,): by FFT, or on grids where blue's cost model prefers it, as C @ x."""
        if self._dense is not None:
            return self._dense @ x
        return self._corr.convolve(self._all, x[None], None)[0][0]

    def _state(self):
        return self.r.copy(), self.d.copy(), self._q.copy(), self._t.copy()

    def _restore(self, t: int) -> None:
        r, d, q, tt = self._snaps[t]
        self.r, self.d, self._q, self._t = r.copy(), d.copy(), q.copy(), tt.copy()
        k = q.size
        self._read[self._rc[k:]] = -1
        self._rc, self._el = self._rc[:k], self._el[:k]
        self.m = t
        self._snaps = {p: v for p, v in self._snaps.items() if p <= t}

    def _reserve(self, rows: int) -> None:
        """Room for `rows` readings (and as many read cells), doubling."""
        if rows <= self._cap:
            return
        n, cap = self.grid.n, max(64, 2 * self._cap)
        size = lambda c: 8 * (2 * c * n + 2 * c * c)  # noqa: E731
        if size(cap) > self.max_bytes:
            cap = rows
            if size(cap) > self.max_bytes:
                raise MemoryError(
                    f'the greedy planners\' posterior needs {size(cap) / 2**30:.2f} GiB for '
                    f'{rows} readings on {n} cells (2 m n + 2 m^2 floats), over '
                    f'POSTERIOR_MAX_BYTES = {self.max_bytes / 2**30:.2f} GiB')
        m, k = self.m, self._rc.size
        U, B = np.empty((cap, n)), np.empty((cap, n))
        G, Y = np.empty((cap, cap)), np.empty((cap, cap))
        U[:m], B[:m], G[:m, :m], Y[:m, :k] = (self._U[:m], self._B[:m], self._G[:m, :m],
                                              self._Y[:m, :k])
        self._U, self._B, self._G, self._Y, self._cap = U, B, G, Y, cap
        self._cells = np.r_[self._cells[:m], np.zeros(cap - m, np.int64)]
        self._e = np.r_[self._e[:m], np.zeros(cap - m)]
