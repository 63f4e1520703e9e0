"""Drone flight and the budget rule (paper III.A), shared by the drone node and the env.

Rules, vectorised over the N drones of a fleet:
- a drone flies straight from cell centre to cell centre at constant speed V, then hovers
  `hover` seconds to sense; the budget cost of a move is the distance flown (eq. 3), hovering
  is free (as in the paper);
- a move the remaining budget cannot pay becomes the land action: the drone lands where it
  is, flies nothing and keeps its (now useless) remaining budget; a move costing exactly the
  remaining budget is paid and leaves 0;
- a landed drone stays landed until `reset`; whatever target it is sent is ignored;
- staying in the current cell is not a move (the legal-move mask excludes it), and asking
  for it is an error, as is a cell outside the grid;
- the slot lasts max over the drones that moved of (move time + hover) (III.A); drones
  landing or landed take no part (0 if nobody moved).
A node flying one drone is a fleet of N = 1.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from smog_common.grid import Grid

__all__ = ['LAND', 'Fleet', 'StepResult', 'flight_position', 'legal_moves']

LAND = -1  # target sentinel: land now (the paper's dummy action)

# Budgets are metres of float arithmetic; a move whose cost equals the remaining budget up to
# round-off (e.g. 50 * sqrt(2) paid from a budget built from the same numbers) is affordable.
_PAY_RTOL = 1e-9


@dataclass(frozen=True)
class StepResult:
    """Outcome of one slot for the N drones (arrays of shape (N,))."""

    cells: np.ndarray          # cell of each drone after the slot
    distances: np.ndarray      # metres flown (= budget spent) this slot
    move_times: np.ndarray     # s in flight this slot
    moved: np.ndarray          # flew, hovered and sensed this slot
    landed_now: np.ndarray     # landed during this slot (asked to, or could not pay)
    forced_land: np.ndarray    # subset of landed_now: asked for a move it could not pay
    landed: np.ndarray         # landed after the slot (landed_now or earlier)
    budgets: np.ndarray        # remaining budget (m) after the slot
    slot_duration: float       # s, max over moved drones of move time + hover

    @property
    def done(self) -> bool:
        """All drones landed: the episode is over."""
        return bool(np.all(self.landed))


def _affordable(cost, budget):
    return cost <= budget + _PAY_RTOL * np.maximum(1.0, budget)


def legal_moves(costs, budgets, landed) -> np.ndarray:
    """(..., n) bool: the budget rule over any leading shape (a fleet's drones, or the drones
    of many simulated futures at once). costs (..., n) metres from each drone's cell; budgets,
    landed (...): affordable cells other than the current one, none once landed."""
    costs = np.asarray(costs)
    # A cell's only zero-cost cell is itself: grid cells have distinct centres.
    mask = _affordable(costs, np.asarray(budgets)[..., None]) & (costs > 0)
    mask &= ~np.asarray(landed)[..., None]
    return mask


class Fleet:
    """N drones on a grid with per-drone budgets B_max (m), speed V (m/s), hover time (s).

    The paper gives neither V nor the hover time (they only set the slot length, not the
    budget); the defaults are a multirotor's survey speed and a few photoionization-detector
    response times. budgets: one value per drone (a scalar is one drone).
    """

    def __init__(self, grid: Grid, budgets, speed: float = 5.0, hover: float = 5.0):
        if not isinstance(grid, Grid):
            raise TypeError(f'grid must be a Grid, got {type(grid).__name__}')
        b = np.array(budgets, dtype=np.float64).reshape(-1)
        if b.size == 0:
            raise ValueError('a fleet needs at least one drone (one budget per drone)')
        if not np.all(np.isfinite(b)) or np.any(b < 0):
            raise ValueError(f'budgets must be finite and >= 0 m, got {budgets!r}')
        if not (math.isfinite(speed) and speed > 0):
            raise ValueError(f'speed must be finite and > 0 m/s, got {speed!r}')
        if not (math.isfinite(hover) and hover >= 0):
            raise ValueError(f'hover must be finite and >= 0 s, got {hover!r}')
        self.grid = grid
        self.b_max = b
        b.setflags(write=False)
        self.speed = float(speed)
        self.hover = float(hover)
        self.cells = np.zeros(b.size, dtype=np.int64)
        self.budgets = b.copy()
        self.landed = np.ones(b.size, dtype=bool)  # nothing flies before reset()

    @property
    def n_drones(self) -> int:
        return self.b_max.size

    @property
    def positions(self) -> np.ndarray:
        """(N, 2) ENU metres of the drones' cells."""
        return self.grid.centre(self.cells)

    @property
    def active(self) -> np.ndarray:
        return ~self.landed

    def reset(self, start_cells, budgets=None) -> None:
        """Place the drones at start cells with full budgets (B_max, or `budgets`), all flying.

        Sensing at the start cells (step 0) costs nothing.
        """
        cells = self.grid._check_cells(np.asarray(start_cells).reshape(-1))
        if cells.size != self.n_drones:
            raise ValueError(f'need {self.n_drones} start cells, got {cells.size}')
        if budgets is not None:
            b = np.array(budgets, dtype=np.float64).reshape(-1)
            if b.shape != self.b_max.shape or not np.all(np.isfinite(b)) or np.any(b < 0):
                raise ValueError(f'budgets must be {self.n_drones} finite values >= 0 m')
            self.budgets = b
        else:
            self.budgets = self.b_max.copy()
        self.cells = cells.copy()
        self.landed = np.zeros(self.n_drones, dtype=bool)

    def costs(self) -> np.ndarray:
        """(N, n) metres from each drone's cell to every cell (eq. 3 cost of each move)."""
        return self.grid.distances_from(self.cells).reshape(self.n_drones, self.grid.n)

    def legal_moves(self) -> np.ndarray:
        """(N, n) bool: affordable cells other than the current one; all False once landed."""
        return legal_moves(self.costs(), self.budgets, self.landed)

    def must_land(self) -> np.ndarray:
        """(N,) bool: flying drones whose budget cannot pay any move (only LAND is left)."""
        return self.active & ~self.legal_moves().any(axis=1)

    def action_mask(self) -> np.ndarray:
        """(N, n + 1) bool over actions 0..n-1 (move to cell) and n (land).

        Land is offered only when no move is (the paper's dummy action), or to a landed drone
        so that every row has a legal action.
        """
        moves = self.legal_moves()
        return np.concatenate([moves, ~moves.any(axis=1, keepdims=True)], axis=1)

    def step(self, targets, land_flags=None) -> StepResult:
        """Fly one slot. targets: (N,) cells or LAND; land_flags: optional (N,) bool, True = land.

        Raises (changing nothing) on a flying drone's out-of-range or stay-in-place target.
        """
        t = np.asarray(targets).reshape(-1)
        if t.size != self.n_drones:
            raise ValueError(f'need {self.n_drones} targets, got {t.size}')
        if t.dtype == bool or not np.issubdtype(t.dtype, np.integer):
            raise TypeError(f'targets must be integer cells or LAND, got {targets!r}')
        want_land = t == LAND
        if land_flags is not None:
            lf = np.asarray(land_flags, dtype=bool).reshape(-1)
            if lf.size != self.n_drones:
                raise ValueError(f'need {self.n_drones} land flags, got {lf.size}')
            want_land = want_land | lf
        flying = self.active
        movers = flying & ~want_land
        bad = movers & ((t < 0) | (t >= self.grid.n))
        if np.any(bad):
            raise ValueError(f'target cell out of range [0, {self.grid.n}) for drones '
                             f'{np.flatnonzero(bad).tolist()}: {t[bad].tolist()}')
        stay = movers & (t == self.cells)
        if np.any(stay):
            raise ValueError(f'drones {np.flatnonzero(stay).tolist()} asked to stay in their '
                             f'cell; that is not a move (land, or pick another cell)')
        dist = np.zeros(self.n_drones)
        if np.any(movers):
            dist[movers] = self.grid.distance(self.cells[movers], t[movers])
        pays = movers & _affordable(dist, self.budgets)
        forced = movers & ~pays
        dist[~pays] = 0.0
        self.budgets = np.where(pays, np.maximum(self.budgets - dist, 0.0), self.budgets)
        self.cells = np.where(pays, t, self.cells).astype(np.int64)
        landed_now = flying & ~pays
        self.landed = self.landed | landed_now
        move_times = dist / self.speed
        slot = float(np.max(move_times[pays]) + self.hover) if np.any(pays) else 0.0
        return StepResult(cells=self.cells.copy(), distances=dist, move_times=move_times,
                          moved=pays, landed_now=landed_now, forced_land=forced,
                          landed=self.landed.copy(), budgets=self.budgets.copy(),
                          slot_duration=slot)


def flight_position(start_xy, target_xy, speed: float, t) -> np.ndarray:
    """Position (..., 2) at time t (s) after leaving start_xy for target_xy at constant speed.

    For a simulated drone publishing its position while in flight; clamps at the target.
    """
    a = np.asarray(start_xy, dtype=np.float64)
    b = np.asarray(target_xy, dtype=np.float64)
    d = b - a
    length = np.hypot(d[..., 0], d[..., 1])
    with np.errstate(divide='ignore', invalid='ignore'):
        frac = np.where(length > 0,
                        np.clip(speed * np.asarray(t, dtype=np.float64) / length, 0, 1), 1.0)
    return a + frac[..., None] * d
