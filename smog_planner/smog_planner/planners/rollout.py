"""Rollout planning on the BLUE posterior variance: the cost-aware greedy, looking ahead.

RolloutVariance (mode `rollout_variance`) scores each candidate move of a drone by simulating
the rest of the mission (or `horizon` slots) with the cost-aware greedy
(greedy.GreedyVariancePerMetre) flying every drone, and takes the candidate whose simulated
future leaves the least total posterior variance sum_i P_ii. This is rollout in Bertsekas'
sense, one step of policy improvement over a base policy: the base policy's own move is among
the candidates, so on the planner's model a rollout over the full horizon never leaves more
variance than the base policy would (greedy per metre spends its budget on whatever is cheap
now; the rollout sees what a hop costs later).

Drones decide in turn, as the greedy planners do: drone i's futures start from the picks of
drones 0..i-1 this slot, its own candidate, then drones i+1..N-1 by the base policy, then whole
slots of the base policy. The posterior does not depend on the readings, so a future is
exactly computable from where the drones read; the budget rule is the Fleet's
(kinematics.legal_moves). Candidates are the drone's `candidates` best cells by the base
policy's score (0: every legal cell).

Batched: the B candidates' futures run side by side. Each keeps its normalised posterior as
the slot's P (n x n, shared) minus its own low-rank part U^T U (one row per simulated reading),
and the base policy's score r_c = sum_i s2_i P_ic^2 is updated by the rank-one identity
    P' = P - u u^T:   r'_c = r_c - 2 u_c (w^T P)_c + u_c^2 (w . u),   w = s2 * u
instead of recomputed, so a simulated reading costs one (B, n) x (n, n) product and O(B n m)
for the m readings simulated so far, never a (B, n, n) array.
"""
from __future__ import annotations

import numpy as np
from scipy.linalg import solve_triangular

from smog_assimilator.blue import BlueParams, factor
from smog_drone_sim.background import correlation_matrix
from smog_drone_sim.kinematics import legal_moves

from .greedy import GreedyVariancePerMetre
from .team_view import TeamView

__all__ = ['RolloutVariance', 'ROLLOUT_MAX_N']

# The futures share the dense n x n posterior: 10^4 cells is already ~0.8 GB per matrix.
ROLLOUT_MAX_N = 10_000


class _Futures:
    """B simulated futures of one slot's team: positions, budgets, and the posterior as
    P - U^T U with its diagonal d and the greedy score numerator r kept up to date."""

    def __init__(self, P, s2, noise, dist, resolution, cells, budgets, landed, readings):
        B = cells.shape[0]
        self.P, self.s2, self.noise, self.dist, self.res = P, s2, noise, dist, resolution
        self.cells, self.budgets, self.landed = cells, budgets, landed
        self.d = np.broadcast_to(np.diag(P), (B, P.shape[0])).copy()
        self.r = np.broadcast_to(s2 @ (P * P), (B, P.shape[0])).copy()
        self.U = np.zeros((B, readings, P.shape[0]))
        self.m = 0
        self.rows = np.arange(B)

    def variance(self) -> np.ndarray:
        """(B,) total posterior variance (units of x_b squared) of each future."""
        return np.maximum(self.d, 0.0) @ self.s2

    def move(self, drone: int, targets=None) -> None:
        """Drone `drone` of every future flies to `targets` (B,), or where the base policy
        sends it; one with no affordable move lands there."""
        if targets is None and self.landed[:, drone].all():
            return
        here, budget = self.cells[:, drone], self.budgets[:, drone]
        costs = self.dist[here]
        if targets is None:
            legal = legal_moves(costs, budget, self.landed[:, drone])
            gain = self.r / (np.maximum(self.d, 0.0) + self.noise)
            score = np.where(legal, gain / np.maximum(costs, self.res), -np.inf)
            targets = np.argmax(score, axis=1)
            flies = legal[self.rows, targets]
            self.landed[:, drone] |= ~flies
        else:
            flies = np.ones(targets.shape, bool)
        self.budgets[:, drone] = np.where(
            flies, np.maximum(budget - costs[self.rows, targets], 0.0), budget)
        self.cells[:, drone] = np.where(flies, targets, here)
        self._read(targets, flies)

    def _read(self, c, flies) -> None:
        # The rank-one update of a reading at cell c[b] in future b (none where ~flies).
        m, U = self.m, self.U[:, :self.m]
        col = self.P[c] - np.matmul(U[self.rows, :, c][:, None], U)[:, 0]
        dc = np.maximum(self.d[self.rows, c], 0.0) + self.noise[c]
        u = col * np.where(flies, 1.0 / np.sqrt(dc), 0.0)[:, None]
        w = self.s2 * u
        wP = w @ self.P - np.matmul(np.matmul(U, w[:, :, None]).transpose(0, 2, 1), U)[:, 0]
        self.r += u * (u * (w * u).sum(axis=1, keepdims=True) - 2.0 * wP)
        self.d -= u * u
        self.U[:, m] = u
        self.m = m + 1


class RolloutVariance(GreedyVariancePerMetre):
    """Greedy per metre as the base policy of a rollout over `horizon` slots (this one
    included; 0 = until every budget is spent), over each drone's `candidates` best cells
    by the base policy's score (0 = all). Same model, noise and ties as GreedyVariance;
    ties between candidates go to the base policy's order. The futures update the dense
    n x n posterior (`_posterior`), so grids over ROLLOUT_MAX_N cells are refused; with
    candidates=1 this is the dense greedy per metre, GreedyVariancePerMetre before
    posterior.GridPosterior."""

    name = 'rollout_variance'

    def __init__(self, alpha: float, delta: float, v0: float = 0.0,
                 sigma_floor: float = BlueParams.sigma_floor, horizon: int = 10,
                 candidates: int = 16):
        super().__init__(alpha, delta, v0, sigma_floor)
        for name, v in (('horizon', horizon), ('candidates', candidates)):
            if isinstance(v, bool) or int(v) != v or v < 0:
                raise ValueError(f'{name} must be an integer >= 0, got {v!r}')
        self.horizon, self.candidates = int(horizon), int(candidates)
        self._corr: dict = {}

    def _correlation(self, grid) -> np.ndarray:
        if grid.n > ROLLOUT_MAX_N:
            raise ValueError(f'RolloutVariance keeps the dense {grid.n} x {grid.n} posterior '
                             f'covariance; grids over ROLLOUT_MAX_N = {ROLLOUT_MAX_N} cells are '
                             f'refused (greedy_variance_per_m has no such limit)')
        if grid not in self._corr:
            c = correlation_matrix(grid.coords, self.params.delta)
            c.setflags(write=False)
            self._corr = {grid: c}
        return self._corr[grid]

    def _posterior(self, view: TeamView):
        """(Pn, sigma, jitter): Pn = S^-1 P S^-1, the dense posterior in normalised space
        (the futures update it in place; the base policy's GridPosterior holds no Pn)."""
        C = self._correlation(view.grid)
        sigma = self._sigma(view)
        obs, counts = np.unique(view.observed_cells, return_counts=True)
        if obs.size == 0:
            return C.copy(), sigma, self.params.jitter
        L, _, jit = factor(C[np.ix_(obs, obs)], self.params.v0 / (counts * sigma[obs] ** 2),
                           self.params.jitter)
        W = solve_triangular(L, C[obs], lower=True, check_finite=False)
        return C - W.T @ W, sigma, jit

    def _noise(self, sigma, jit):
        # Normalised noise of one new reading per cell, floored as blue.py floors it.
        return np.maximum(self.params.v0 / sigma ** 2, jit)

    @staticmethod
    def _reductions(Pn, s2, noise):
        # sum_i P_ic^2 / (P_cc + v0) with P = S Pn S: the sigma_c^2 cancels.
        return (s2 @ (Pn * Pn)) / (np.clip(np.diag(Pn), 0.0, None) + noise)

    def joint_actions(self, view: TeamView) -> np.ndarray:
        return self.in_turn(view)[0]

    def in_turn(self, view: TeamView, picks=None) -> tuple[np.ndarray, list]:
        """(actions (N,), [(drone, candidates, values)]): the joint action and, for each drone
        that moves, in drone order, its candidate cells (the base policy's order) and the total
        variance left by each one's future (`_values`; one candidate: [0], not simulated).
        picks: (N,) actions to take instead of the argmin (e.g. a student's), so that drone
        j's candidates are valued after drones 0..j-1 took picks[:j] (a drone with no legal
        cell lands whatever its pick; one picked to land is landed for the futures after)."""
        grid, n, N = view.grid, view.grid.n, view.n_drones
        out = np.full(N, n, dtype=np.int64)
        scored: list = []
        if not view.action_mask[:, :n].any():
            return out, scored
        Pn, sigma, jit = self._posterior(view)
        s2, noise = sigma ** 2, self._noise(sigma, jit)
        dist = grid.distances_from(np.arange(n)).reshape(n, n)
        cells, budgets = view.cells.copy(), view.budgets.copy()
        landed = ~view.action_mask[:, :n].any(axis=1)
        for i in np.flatnonzero(~landed):
            gain = self._reductions(Pn, s2, noise)
            score = np.where(view.action_mask[i, :n], self._score(view, i, gain), -np.inf)
            order = np.argsort(-score, kind='stable')[:int(np.isfinite(score).sum())]
            cand = order[:self.candidates] if self.candidates else order
            values = np.zeros(1) if cand.size == 1 else self._values(
                Pn, s2, noise, dist, grid.resolution, cand, i, cells, budgets, landed)
            scored.append((int(i), cand, values))
            c = int(cand[np.argmin(values)]) if picks is None else int(picks[i])
            out[i] = c
            if c == n:
                landed[i] = True
                continue
            budgets[i] = max(budgets[i] - dist[cells[i], c], 0.0)
            cells[i] = c
            col = Pn[:, c].copy()
            Pn -= np.outer(col, col) / (max(col[c], 0.0) + noise[c])
        return out, scored

    def _values(self, P, s2, noise, dist, res, cand, i, cells, budgets, landed):
        """(B,) total variance left by each candidate's future. cells/budgets: the team after
        this slot's picks so far (drones < i have moved)."""
        N, B = cells.size, cand.size
        # Every move costs at least one grid step, so a budget pays at most b / res of them,
        # and a slot in which nobody moves ends every future.
        moves = np.where(landed, 0, np.floor(budgets / res + 1e-9)).max()
        slots = self.horizon - 1 if self.horizon else int(moves) + 1
        readings = N - i + N * slots
        f = _Futures(P, s2, noise, dist, res, np.tile(cells, (B, 1)), np.tile(budgets, (B, 1)),
                     np.tile(landed, (B, 1)), readings)
        f.move(i, cand)
        for j in range(i + 1, N):
            f.move(j)
        for _ in range(slots):
            if f.landed.all():
                break
            for j in range(N):
                f.move(j)
        return f.variance()
