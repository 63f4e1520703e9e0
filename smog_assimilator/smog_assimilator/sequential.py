"""Sequential BLUE: each slot's analysis from the previous one instead of a re-solve.

Same estimator as blue.blue_analysis on all readings so far (normalised space, merged
repeats, sigma floor, jitter; notation of blue.py), carried from slot to slot as a BlueResult
holding the Cholesky factor L of A = C[o, o] + diag(noise) over the k distinct observed
cells and q = diag(C[:, o] A^-1 C[o, :]) (variance = sigma^2 (1 - q)). A slot's readings:

* at observed cells change their merged mean (d, so w = A^-1 d) and, for v0 > 0, lower
  their noise: a diagonal change Delta of A at rows U, folded into L by rank-one updates
  (only L[p:, p:] moves; all of a slot's in one sweep, _diag_updates) and into q by Woodbury,
      q -= diag(G (Delta^-1 + A^-1_UU)^-1 G^T),   G = C[:, o] A^-1[:, U];
* at new cells extend L by a block row, L21 = L^-1 C[o, new], L22 = chol(S) with
  S = C[new, new] - L21^T L21 + diag(noise) (blue.factor), and
      q += colsum((L22^-1 (C[new, :] - Y^T C[o, :]))^2),   Y = L^-T L21 = A^-1 C[o, new]
  (the new cells' posterior covariance columns: the Kalman update of a block of cells).

w, G, Y and the counterfactuals share one C[:, o] pass (correlation._sweep: one FFT per column on a
grid), so a slot with m readings costs O(k^2 m) for the factor and O(n log n) per column
(at most m + 1) instead of the re-solve's O(k^3 + n k^2); memory O(k^2 + n m), never n x n.
Where the batch would raise the jitter (a block not numerically positive definite) the slot
falls back to the batch re-solve, and stays there while the jitter is raised: the batch
escalates afresh every slot, so matching it exactly needs its own factorisation.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.linalg import LinAlgError, cho_solve, solve_triangular

from .blue import BlueParams, BlueResult, _analyse, _merge, blue_analysis, factor
from .validation import _as_float_vector, _as_index_vector

__all__ = ['SequentialBlue']

# Normalised posterior variance (diag(C) = 1; relative to the noise where that is larger)
# below which a new cell is as good as observed: its pivot is rounding.
_PIVOT_TOL = 1e-10


def _diag_updates(L, rows, deltas, Le, block=32):
    """In place, the factor of L L^T + sum_l deltas[l] e_rows[l] e_rows[l]^T (the updates
    applied in order; only L[min(rows):, min(rows):] changes), or LinAlgError.
    Le = L^-1 e_rows (k, r), which the caller has (A^-1 e_rows = L^-T Le).

    Gill, Golub, Murray and Saunders (1974), method C1: for one update, with
    u = L^-1 e_p sqrt|delta| and s_j = 1 + sign(delta) sum_{i<j} u_i^2, the new factor is
    L M, M = diag(sqrt(s_{j+1} / s_j)) + tril(u g^T, -1), g_j = sign u_j / sqrt(s_j s_{j+1}):
    column j is scaled and gains g_j sum_{i>j} u_i L[:, i]. The next update's u is
    M^-1 (L^-1 e_p' sqrt|delta'|), O(t) by the same recurrence. All updates then go in one
    sweep right to left, a block of columns at a time: the block's columns and each
    update's running tail sum_{i>j} u_i (L M_1 ... M_{l-1})[:, i] map linearly, so the r
    updates compose into one small matrix and one matmul per block: one pass over L instead
    of r (np.cumsum along an axis is several times slower still).
    """
    p0 = int(min(rows))
    T = L[p0:, p0:]
    t, r = T.shape[0], len(rows)
    signs = np.where(np.asarray(deltas) > 0, 1.0, -1.0)
    V = Le[p0:] * np.sqrt(np.abs(deltas))
    U, scale, gain = np.empty((r, t)), np.empty((r, t)), np.empty((r, t))
    for e in range(r):
        u = V[:, e]
        U[e] = u
        s = 1.0 + signs[e] * np.concatenate([[0.0], np.cumsum(u * u)])
        if not s[-1] > 0.0:
            raise LinAlgError('BLUE: a noise change left A not positive definite')
        scale[e] = np.sqrt(s[1:] / s[:-1])
        gain[e] = signs[e] * u / np.sqrt(s[:-1] * s[1:])
        # Later updates' vectors through M_l^-1: z = (v - u c) / scale with
        # c_i = sign sum_{j<i} u_j v_j / s_i.
        W = V[:, e + 1:]
        uW = u[:, None] * W
        c = signs[e] * (np.cumsum(uW, axis=0) - uW) / s[:-1, None]
        V[:, e + 1:] = (W - u[:, None] * c) / scale[e][:, None]
    # One block of columns: [cols; tails] <- G_e [cols; tails] for update e (the identity
    # left of its row: u = 0 there); composed for all blocks at once, padded to whole blocks.
    nblk = -(-t // block)
    pad = nblk * block - t
    U, gain = (np.pad(x, ((0, 0), (0, pad))).reshape(r, nblk, block) for x in (U, gain))
    scale = np.pad(scale, ((0, 0), (0, pad)), constant_values=1.0).reshape(r, nblk, block)
    diag = np.arange(block)
    G = np.zeros((r, nblk, block + 1, block + 1))
    G[:, :, :block, :block] = (gain[..., :, None] * np.triu(np.ones((block, block)), 1)
                               * U[..., None, :])
    G[:, :, diag, diag] = scale
    G[:, :, :block, block] = gain
    G[:, :, block, :block] = U
    G[:, :, block, block] = 1.0
    K = np.broadcast_to(np.eye(block + r), (nblk, block + r, block + r)).copy()
    rows_of = np.r_[diag, 0]
    for e in range(r):
        rows_of[block] = block + e
        K[:, rows_of] = G[e] @ K[:, rows_of]
    cols = T.T  # cols[j] = T[:, j], zero above entry j
    tails = np.zeros((r, t))
    for blk in range(nblk - 1, -1, -1):
        a, b = blk * block, min(blk * block + block, t)
        Kb = K[blk]
        if b - a < block:  # the last block, padded
            keep = np.r_[0:b - a, block:block + r]
            Kb = Kb[np.ix_(keep, keep)]
        X = np.empty((b - a + r, t - a))
        X[:b - a] = cols[a:b, a:]
        X[b - a:] = tails[:, a:]
        X = Kb @ X
        cols[a:b, a:] = X[:b - a]
        tails[:, a:] = X[b - a:]


class SequentialBlue:
    """BLUE over the growing readings of one episode: start(), then extend() per slot.

    extend(prev, cells, y) returns the analysis of prev's readings plus these, as
    blue_analysis on all of them would (compute_variance=True), and leaves prev as it was:
    the caller keeps whichever result it accepts. x_b, coords, params as blue_analysis.
    """

    def __init__(self, x_b, coords, params: BlueParams, method: str = 'auto'):
        self.params = params
        self.method = method
        self.x_b = _as_float_vector('x_b', x_b)
        self.coords = coords
        self._start = blue_analysis(self.x_b, [], [], coords, 0.0, 0.0, params=params,
                                    method=method)  # validates the inputs, finds the grid
        self.sigma = self._start.sigma
        self._corr = self._start._corr
        self.n = self.x_b.size
        self.refactored = 0  # slots extend() re-solved from scratch (the jitter fallback)

    def start(self) -> BlueResult:
        """The analysis of no readings (x_a = x_b)."""
        return self._start

    def resolve(self, cells, y, groups: Sequence | None = None) -> BlueResult:
        """blue_analysis of these readings (all of them), from scratch."""
        return blue_analysis(self.x_b, cells, y, self.coords, 0.0, 0.0, params=self.params,
                             groups=groups, compute_variance=True, method=self.method)

    def extend(self, prev: BlueResult, cells, y, groups: Sequence | None = None) -> BlueResult:
        """The analysis with readings y at `cells` added to prev's (an earlier result of this
        object). groups: reading-index groups (into prev's readings then these) whose
        counterfactual maps are wanted, as blue_analysis(groups=...)."""
        cells = _as_index_vector('cells', cells, self.n)
        y = _as_float_vector('y', y, cells.size)
        y_all = np.concatenate([prev._y, y])
        if prev.obs_cells.size == 0 and cells.size == 0:  # still nothing: x_a = x_b
            return self.resolve(cells, y_all, groups)
        if prev.jitter_used == self.params.jitter:
            try:
                return self._extend(prev, cells, y_all, groups)
            except LinAlgError:
                pass
        self.refactored += 1
        return self.resolve(np.concatenate([prev.obs_cells[prev._inverse], cells]), y_all, groups)

    def _extend(self, prev, cells, y_all, groups):
        params, sigma, k = self.params, self.sigma, prev.obs_cells.size
        jit = prev.jitter_used
        # Rows of the merged observations: observed cells keep theirs, new ones follow.
        row = np.full(self.n, -1, dtype=np.intp)
        row[prev.obs_cells] = np.arange(k)
        new = np.unique(cells[row[cells] < 0])
        row[new] = k + np.arange(new.size)
        obs = np.concatenate([prev.obs_cells, new])
        inverse = np.concatenate([prev._inverse, row[cells]])
        counts, ybar = _merge(inverse, y_all, obs.size)
        sigma_o = sigma[obs]
        noise = np.maximum(params.noise_base(counts, sigma_o), jit)
        U = np.flatnonzero(noise[:k] != prev._noise)  # repeats whose noise fell (v0 > 0)
        delta = noise[U] - prev._noise[U]

        L = prev._chol
        extra = []
        if U.size:
            eye = np.zeros((k, U.size))
            eye[U, np.arange(U.size)] = 1.0
            Le = solve_triangular(L, eye, lower=True, check_finite=False)
            Z = solve_triangular(L, Le, lower=True, trans='T', check_finite=False)  # A^-1[:, U]
            woodbury = np.linalg.inv(np.diag(1.0 / delta) + Z[U])
            L = np.array(L, order='F')
            _diag_updates(L, U, delta, Le)
            extra.append(Z)
        C_new = self._corr.rows(new)  # C[new, :] (m, n): table slices on a grid
        chol = L
        if new.size:
            B = C_new[:, prev.obs_cells].T  # C[o, new]
            L21 = (solve_triangular(L, B, lower=True, check_finite=False) if k
                   else np.zeros((0, new.size)))
            L22, _, jit_new = factor(C_new[:, new] - L21.T @ L21,
                                     params.noise_base(counts[k:], sigma_o[k:]), jit)
            # A new cell's posterior variance (its pivot^2 less its noise) at rounding level:
            # it is as good as observed already (coincident points), and rounding decides
            # whether the batch raises the jitter.
            if jit_new != jit or (np.diag(L22) ** 2 - noise[k:]
                                  < _PIVOT_TOL * np.maximum(1.0, noise[k:])).any():
                raise LinAlgError('the batch may raise the jitter')
            if k:
                extra.append(solve_triangular(L, L21, lower=True, trans='T',
                                              check_finite=False))  # Y
            chol = np.empty((obs.size, obs.size), order='F')
            chol[:k, :k] = L
            chol[:k, k:] = 0.0
            chol[k:, :k] = L21.T
            chol[k:, k:] = L22
        d = (ybar - self.x_b[obs]) / sigma_o
        w = cho_solve((chol, True), d, check_finite=False)
        res = BlueResult(params=params, method=self.method, x_a=None, sigma=sigma,
                         corr=self._corr, obs_cells=obs, obs_counts=counts,
                         obs_inverse=inverse, y=y_all, ybar=ybar, noise=noise, chol=chol, w=w,
                         s=np.concatenate([prev._s, C_new @ sigma]), jitter_used=jit,
                         grid=prev.grid)
        # Z and Y live on prev's rows: zero on the new ones.
        extra = np.vstack([np.hstack(extra), np.zeros((new.size, U.size + new.size))]) \
            if extra else None
        P = _analyse(res, self.x_b, groups, want_s=False, extra=extra)
        prev.variance  # noqa: B018 - computes prev._q if prev's variance was lazy
        q = prev._q
        if U.size:
            G = P[:U.size]
            q = q - np.einsum('in,in->n', woodbury @ G, G)
        if new.size:
            X = C_new - P[U.size:] if k else C_new
            X = solve_triangular(L22, X, lower=True, check_finite=False)
            q = q + np.einsum('in,in->n', X, X)
        res._set_variance(q)
        return res
