"""What the improved learner sees: a table of features per (drone, action), not the map.

The paper's observation is the analysis map x_a / max(x_a) with positions and budgets: a
network must learn from it, for each of the 101 actions separately, where the information
is and what it costs to get there. Here each action a of drone i gets F = N_FEATURES numbers
that mean the same thing on every plume and in every cell, and one network shared by the
actions scores them (c51_config.C51Config.cell_features): what it learns about one cell
holds for all cells. For a cell c (distances d from the drone's cell, D the grid's diagonal):

 0 g_c / max g          variance reduction of one more reading at c (the greedy's score,
                        GreedyVariance.variance_reductions), relative to the best legal cell
 1 g_c / sum_i P_ii     the same as a fraction of the map's remaining posterior variance
 2 (g/d)_c / max (g/d)  reduction per metre (the cost-aware greedy's score), relative
 3 d_c / D              how far
 4 d_c / budget         what share of the drone's remaining budget the move costs (<= 2)
 5 budget / D           the remaining budget (all rows; /10)
 6 G_c / max G          reduction available within 2 cells of c (what the next moves find)
 7 x_a_c / max x_a      the analysis there
 8 sqrt(P_cc / max P)   the posterior standard deviation there
 9 teammate distance    from c to the nearest other active drone's cell, / D (1: none)
10 visits               readings already taken at c (min(count, 3) / 3)
11 legal                1 if the move is affordable
12 land                 1 on the land action's row (every other feature 0 there but 5)

Maxima run over the drone's legal cells (1 where there are none). The features are a pure
function of the TeamView, BLUE's parameters and `picks`, so the env, the ROS policy node and
any replay of a mission compute the same numbers.

Drones choose in turn (`act_in_turn`), as the greedy planners do: drone j's features count
the cells drones 0..j-1 picked this slot as if already read (g, visits) and as where those
teammates will be (teammate distance). Without that, two drones scored the same best cell
alike and went there together (measured on 20 held-out plumes: 32 of 161 slots).
"""
from __future__ import annotations

import numpy as np

from smog_common.grid import Grid

from .greedy import GreedyVariance
from .team_view import TeamView

N_FEATURES = 13
NEIGHBOURHOOD_CELLS = 2


def _neighbourhood(grid: Grid) -> np.ndarray:
    d = grid.distances_from(np.arange(grid.n)).reshape(grid.n, grid.n)
    return (d <= NEIGHBOURHOOD_CELLS * grid.resolution * (1 + 1e-9)).astype(np.float64)


class CellFeatures:
    """features(view) -> (N, (n + 1) * N_FEATURES) float32 (module doc); with `rows`, only
    those drones' rows are computed (the others are 0): a drone choosing in turn needs its
    own, and a row does not depend on which others are computed with it."""

    def __init__(self, alpha: float, delta: float, v0: float = 0.0):
        self.greedy = GreedyVariance(alpha, delta, v0)
        self._near: dict = {}

    def __call__(self, view: TeamView, picks=(), rows=None) -> np.ndarray:
        """picks: the actions of drones 0..len(picks)-1 this slot (cells; land = n); rows:
        the drones whose features are wanted (default: all)."""
        grid, n, N = view.grid, view.grid.n, view.n_drones
        if grid not in self._near:
            self._near = {grid: _neighbourhood(grid)}
        picked = [int(c) for c in picks if 0 <= c < n]
        where = np.array(view.cells, dtype=np.int64)
        for j, c in enumerate(picks):
            if 0 <= c < n:
                where[j] = c
        g = np.clip(self.greedy.variance_reductions(view, picked), 0.0, None)
        # the maps as a policy node receives them (float32), so that every path sees one input
        x_a, var = (np.clip(np.asarray(v, np.float32).astype(np.float64), 0.0, None)
                    for v in (view.x_a, view.variance))
        total = max(float(var.sum()), 1e-12)
        around = self._near[grid] @ g
        diag = float(np.hypot(grid.width, grid.height) * grid.resolution)
        rel = lambda v, legal: v / max(float(v[legal].max()) if legal.any() else 0.0, 1e-12)  # noqa: E731
        sd = np.sqrt(var / max(float(var.max()), 1e-12))
        visits = np.minimum(np.bincount(np.concatenate([view.observed_cells, picked]).astype(
            np.int64), minlength=n), 3) / 3.0
        d_mate = grid.distances_from(where).reshape(N, n)
        out = np.zeros((N, n + 1, N_FEATURES), np.float32)
        for i in range(N) if rows is None else rows:
            legal = view.action_mask[i, :n]
            d, budget = grid.distances_from(view.cells[i]), float(view.budgets[i])
            others = [j for j in range(N) if j != i and view.active[j]]
            f = out[i, :n]
            f[:, 0] = rel(g, legal)
            f[:, 1] = g / total
            f[:, 2] = rel(g / np.maximum(d, grid.resolution), legal)
            f[:, 3] = d / diag
            f[:, 4] = np.minimum(d / max(budget, 1e-9), 2.0)
            f[:, 6] = rel(around, legal)
            f[:, 7] = x_a / max(float(x_a.max()), 1e-12)
            f[:, 8] = sd
            f[:, 9] = d_mate[others].min(axis=0) / diag if others else 1.0
            f[:, 10] = visits
            f[:, 11] = legal
            out[i, :, 5] = min(budget / diag, 10.0) / 10.0
            out[i, n, 12] = 1.0
        return out.reshape(N, -1)


def act_in_turn(net, encode, masks, epsilon: float, rngs, live) -> tuple[np.ndarray, np.ndarray]:
    """The joint epsilon-greedy action of a cell-feature learner, drones choosing in drone
    order: drone j acts (BatchedC51.act, its row alone live, so it draws from rngs[j] exactly
    what a joint act would) on encode(picks of drones 0..j-1) -> (N, obs_dim), of which only
    row j = len(picks) is read (CellFeatures' rows=(j,) computes just it). Returns the
    actions and, per drone, the observation it chose from (rows not live: land)."""
    n_rows = net.n_agents
    actions = np.full(n_rows, net.n_actions - 1, np.int64)
    seen = np.zeros((n_rows, net.obs_dim), np.float32)
    for j in range(n_rows):
        obs = encode(actions[:j])
        seen[j] = obs[j]
        if live[j]:
            only = np.zeros(n_rows, np.bool_)
            only[j] = True
            actions[j] = net.act(obs, masks, epsilon, rngs, only)[j]
    return actions, seen


def features_for(net) -> CellFeatures:
    """The features a cell-feature learner was trained on: BLUE's parameters of the mission
    in its checkpoint's metadata (the trainer writes them)."""
    m = net.metadata.get('mission')
    if not m:
        raise ValueError('a cell-feature C51 checkpoint needs its mission (alpha, delta, v0) '
                         'in its metadata; this one has none')
    return CellFeatures(m['alpha'], m['delta'], m['v0'])
