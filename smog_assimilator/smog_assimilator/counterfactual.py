"""Counterfactual analyses (difference rewards, paper eq. 6) from the BLUE's factorisation.

The analysis with a group b of observations removed comes from the same factorisation as
the analysis (block leave-one-out through the blocks of A^-1; notation of blue.py):
x_a^{-b} = x_a - S C[:, o] u_b,  with u_b = A^-1[:, b] (A^-1_bb)^-1 w_b when b removes whole
cells; partly removed merged cells (a cell keeps some of its readings) are a noise/mean
change at that cell and are folded in with a Woodbury step, so the result equals a re-solve
on the reduced (re-merged) observation set. The mean of x_a^{-b}, all the reward needs, costs
O(k) per group once s = C[o, :] sigma is known (accumulated in the analysis pass).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.linalg import cho_solve

from .correlation import _flush_small, _sweep
from .validation import _as_index_vector


class Counterfactuals:
    """BlueResult's counterfactuals: counterfactuals(groups) / counterfactual_means(groups),
    the analyses (and their means) with each group of observation indices removed, from the
    factorisation (chol, w, noise, merged observations) a BlueResult holds."""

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


def _minus(x_a, sigma, P):
    """x_a - sigma * P row by row, in P's memory (P is (G, n) and no longer needed)."""
    P *= -sigma
    P += x_a
    return P
