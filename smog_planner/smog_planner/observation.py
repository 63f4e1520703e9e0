"""What a policy sees: the global state s_t = (p_t, b_t, x_a_t) of paper III.B as one vector,
plus which drone it is. The in-process env and the policy node both encode through here.

Layout for N drones on an n-cell grid (obs_dim = n + 4N):
  [0, n)            x_a / max(x_a)          analysis, scaled to <= 1 (BLUE may dip below 0)
  [n, n + 2N)       (x, y) / map extent     drone positions, ENU, in [0, 1]
  [n + 2N, n + 3N)  budget / 1000 m         remaining budgets in km
  [n + 3N, n + 4N)  one-hot of this drone   independent learners share the state input
The state() of the env is the same vector without the last block.
"""
from __future__ import annotations

import numpy as np

from smog_common.grid import Grid

BUDGET_SCALE_M = 1000.0


def obs_dim(n_cells: int, n_drones: int) -> int:
    return n_cells + 4 * n_drones


def encode_state(grid: Grid, x_a, positions, budgets) -> np.ndarray:
    """(n + 3N,) float32 global state from the analysis (n,), positions (N, 2), budgets (N,)."""
    # Maps travel as float32 (PollutionMap): round here too, so a policy node and the
    # in-process env feed the network the very same numbers.
    x_a = np.asarray(x_a, dtype=np.float32).astype(np.float64)
    top = float(np.max(x_a)) if x_a.size else 0.0
    x0, x1, y0, y1 = grid.extent
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
    p = (p - [x0, y0]) / [x1 - x0, y1 - y0]
    return np.concatenate([x_a / top if top > 0 else np.zeros_like(x_a), p.reshape(-1),
                           np.asarray(budgets, dtype=np.float64) / BUDGET_SCALE_M]
                          ).astype(np.float32)


def encode_observations(state: np.ndarray, n_drones: int) -> np.ndarray:
    """(N, n + 4N) per-drone observations: the shared state plus each drone's one-hot."""
    return np.concatenate([np.tile(state, (n_drones, 1)),
                           np.eye(n_drones, dtype=np.float32)], axis=1)
