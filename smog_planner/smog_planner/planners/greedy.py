"""Greedy sensor placement on the BLUE posterior variance: GreedyVariance (the most variance
removed per reading) and GreedyVariancePerMetre (per metre flown: the default planner).

Below policies.py, because rollout.py (which looks ahead with the per-metre one) and
features.py (which scores cells as GreedyVariance does) build on them.
"""
from __future__ import annotations

import numpy as np

from smog_assimilator.blue import BlueParams

from .posterior import GridPosterior
from .team_view import Policy, TeamView

__all__ = ['GreedyVariance', 'GreedyVariancePerMetre', 'GREEDY_EXACT_MAX']

# The most cells a greedy drone re-scores exactly when rounding leaves them close to its
# best (one pass over the posterior's factor each); 2 on average on the default grid.
GREEDY_EXACT_MAX = 64


class GreedyVariance(Policy):
    """Sequential greedy sensor placement on the BLUE posterior variance.

    Each slot, drones in drone order pick the legal cell c that most reduces the total
    posterior variance sum_i P_ii of the BLUE analysis, given every observation so far and
    the picks of the drones before them this slot. For a Gaussian posterior P, a reading at c
    with noise v0 removes sum_i P_ic^2 / (P_cc + v0). After each pick P gets the matching
    rank-1 update, so the next drone sees it. The posterior does not depend on the readings,
    only on where they were taken: the policy needs x_b (for sigma), not x_a.

    Same model as smog_assimilator.blue: B = S C S with S = diag(BlueParams.sigma(x_b)),
    C = exp(-delta d), observations of one cell merged (noise v0 / count, floored at the
    jitter, which is raised where blue.factor would raise it), so a v0 = 0 reading is scored
    exactly as blue_analysis would assimilate it.
    Distances flown do not enter the score (classical greedy); budgets only act through the
    legal-action mask. Ties go to the lowest cell index.

    Cost (posterior.GridPosterior, on the grid's structure): the posterior is C - U^T U
    with one row per reading, kept between the slots of an episode, so a reading costs two
    passes over U and one FFT convolution, O(m n + n log n) for m readings so far, and a
    slot's picks that the next slot reads are not computed again. Memory 2 m n + 2 m^2
    floats, never n^2 (over posterior.POSTERIOR_MAX_BYTES a mission is refused). The
    scores are running sums, good to ~1e-6 of themselves late in an episode where sigma
    spans orders of magnitude; the cells their rounding bound leaves close to a drone's
    best (up to GREEDY_EXACT_MAX) are re-scored as sums of squares, as exact as the dense
    posterior was. The picks are the dense greedy's, except where its own rounding decided
    (between cells already read when v0 = 0, whose gains it had to ~1e-3 only).
    """

    name = 'greedy_variance'
    needs_background = True

    def __init__(self, alpha: float, delta: float, v0: float = 0.0,
                 sigma_floor: float = BlueParams.sigma_floor):
        self.params = BlueParams(alpha=alpha, delta=delta, v0=v0, sigma_floor=sigma_floor)
        self._post: GridPosterior | None = None

    def _sigma(self, view: TeamView) -> np.ndarray:
        if view.x_b is None:
            raise ValueError('GreedyVariance needs the background x_b in the TeamView')
        # x_b as a policy node receives it (float32), so both paths score the same numbers.
        return self.params.sigma(np.asarray(view.x_b, dtype=np.float32).astype(np.float64))

    def _observed(self, view: TeamView, extra_cells=()) -> GridPosterior:
        """The posterior after view.observed_cells then extra_cells, all merged."""
        sigma = self._sigma(view)
        post = self._post
        # One posterior per background (an episode's x_b), its rows reused across slots.
        if post is None or post.grid != view.grid or not np.array_equal(post.sigma, sigma):
            post = self._post = GridPosterior(view.grid, self.params, sigma)
        cells = np.concatenate([view.observed_cells, np.asarray(extra_cells, np.int64)])
        post.observe(cells, view.observed_cells.size)
        return post

    def variance_reductions(self, view: TeamView, extra_cells=()) -> np.ndarray:
        """(n,) drop of the total posterior variance (units of x_b squared) from one more
        reading at each cell, given view.observed_cells plus extra_cells (the fast scores:
        to ~1e-13 of the episode's largest, the class doc says where that is coarse)."""
        return self._observed(view, extra_cells).gains()

    def joint_actions(self, view: TeamView) -> np.ndarray:
        n, N = view.grid.n, view.n_drones
        out = np.full(N, n, dtype=np.int64)
        movers = [i for i in range(N) if view.action_mask[i, :n].any()]
        if not movers:
            return out
        post = self._observed(view)
        for i in movers:
            legal, per = view.action_mask[i, :n], self._per(view, i)
            score = np.where(legal, post.gains() / per, -np.inf)
            c = int(np.argmax(score))
            # The cells that may beat c within the scores' rounding: decided exactly.
            slack = post.gain_errors() / per
            close = np.flatnonzero(legal & (score + slack >= score[c] - slack[c]))
            if close.size > GREEDY_EXACT_MAX:
                close = np.sort(close[np.argsort(-score[close], kind='stable')]
                                [:GREEDY_EXACT_MAX])
            if close.size > 1:
                exact = post.exact_gains(close) / (per if np.isscalar(per) else per[close])
                c = int(close[np.argmax(exact)])
            out[i] = c
            post.pick(c)
        return out

    def _per(self, view: TeamView, drone: int):
        """What a drone's gains are divided by to score its moves (1: the gain itself)."""
        return 1.0

    def _score(self, view: TeamView, drone: int, gain: np.ndarray) -> np.ndarray:
        return gain / self._per(view, drone)


class GreedyVariancePerMetre(GreedyVariance):
    """Cost-aware greedy sensor placement: as GreedyVariance, but each drone picks the cell
    with the largest variance reduction per metre of the flight there, gain / max(d, res),
    where d is the distance from its cell and res the grid step (one move's least cost).

    The budget is metres of flight (paper eq. 3), so information per metre is what a budget
    buys; the classical greedy spends it on long hops. Same model, posterior updates and ties
    as GreedyVariance.
    """

    name = 'greedy_variance_per_m'

    def _per(self, view: TeamView, drone: int) -> np.ndarray:
        d = view.grid.distances_from(int(view.cells[drone]))
        return np.maximum(d, view.grid.resolution)
