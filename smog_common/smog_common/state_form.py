"""The one check of a global state's form, whatever came before it, without ROS: the fields of
a smog_msgs/GlobalState as arrays (StateIn) and why they are malformed (state_problem). The
policies and the simulated drone judge states by it (state_gate.StateGate), the demo's report
(smog_bringup/report.py) the states of a recording.

A state is malformed when
- its shape is wrong: not one id, position, budget and active flag per drone, no drones,
  ids not distinct, analysis and variance not of one grid, or not of the known grid (the
  mission's, where the reader knows it), a position off it;
- its values are: an analysis, variance or budget not finite, a variance or budget below 0,
  `done` while a drone is active or not done while none is.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .convert import map_grid, map_values, xy
from .grid import Grid


@dataclass(frozen=True)
class StateIn:
    """The fields of a GlobalState message the nodes use (from_msg)."""

    episode: int
    step: int
    drone_ids: tuple
    xy: np.ndarray        # (N, 2) positions, ENU m
    budgets: np.ndarray   # (N,) m
    active: np.ndarray    # (N,) bool
    grid: Grid            # the analysis map's
    variance_grid: Grid
    x_a: np.ndarray       # (n,) ppm
    variance: np.ndarray  # (n,) ppm^2
    done: bool

    @classmethod
    def from_msg(cls, m, max_cells: int) -> StateIn:
        """The fields of a smog_msgs/GlobalState; ValueError for per-drone fields that are not
        one per drone (before any map is converted: a state wrong in both is refused for
        them) and for a map it cannot convert (named)."""
        ids, positions = tuple(m.drone_ids), xy(m.positions)
        budgets, active = np.asarray(m.budgets, np.float64), np.asarray(m.active, bool)
        why = _lengths_problem(ids, positions, budgets, active)
        if why:
            raise ValueError(why)
        grid, x_a = _map('analysis', m.analysis, max_cells)
        variance_grid, variance = _map('variance', m.variance, max_cells)
        return cls(int(m.episode), int(m.step), ids, positions, budgets, active, grid,
                   variance_grid, x_a, variance, bool(m.done))

    @property
    def key(self) -> tuple[int, int]:
        return (self.episode, self.step)

    @cached_property
    def cells(self) -> np.ndarray:
        """(N,) the drones' cells (of a judged state: on the grid)."""
        return np.asarray(self.grid.cell_of(self.xy[:, 0], self.xy[:, 1]),
                          np.int64).reshape(-1)

    def same_as(self, other: StateIn) -> bool:
        return (self.key == other.key and self.drone_ids == other.drone_ids
                and self.done == other.done and self.grid == other.grid
                and self.variance_grid == other.variance_grid
                and all(np.array_equal(getattr(self, f), getattr(other, f))
                        for f in ('xy', 'budgets', 'active', 'x_a', 'variance')))


def _map(name: str, msg, max_cells: int) -> tuple[Grid, np.ndarray]:
    try:
        return map_grid(msg), map_values(msg, max_cells)
    except ValueError as e:
        raise ValueError(f'{name}: {e}') from None


def grid_text(g: Grid) -> str:
    """How a refusal names a grid: '4 x 3 grid of 50 m at (100.0, -200.0)'."""
    return f'{g.width} x {g.height} grid of {g.resolution:g} m at {g.origin}'


def state_problem(s: StateIn, grid: Grid | None = None) -> str | None:
    """Why s is not a well-formed global state (the first problem found: its shape, then its
    values), None if it is. grid: the known grid its maps must be on (None: any)."""
    return _shape_problem(s, grid) or _value_problem(s)


def _lengths_problem(ids, positions, budgets, active) -> str | None:
    n = len(ids)
    if (positions.shape, budgets.shape, active.shape) != ((n, 2), (n,), (n,)):
        return (f'drone_ids, positions, budgets and active differ in length: {n} drone ids, '
                f'{len(positions)} positions, {budgets.size} budgets, {active.size} active '
                'flags')
    return None


def _shape_problem(s: StateIn, grid: Grid | None) -> str | None:
    for name in ('episode', 'step'):
        v = getattr(s, name)
        if isinstance(v, bool) or int(v) != v or v < 0:
            return f'{name} {v!r} is not an integer >= 0'
    why = _lengths_problem(s.drone_ids, s.xy, s.budgets, s.active)
    if why:
        return why
    if not s.drone_ids:
        return 'no drones'
    if len(set(s.drone_ids)) != len(s.drone_ids):
        return f'drone ids not distinct: {list(s.drone_ids)}'
    if s.variance_grid != s.grid:
        return f'analysis on a {grid_text(s.grid)}, variance on a {grid_text(s.variance_grid)}'
    if grid is not None and s.grid != grid:
        return f'maps on a {grid_text(s.grid)}, not the {grid_text(grid)} of this mission'
    if s.x_a.shape != (s.grid.n,) or s.variance.shape != (s.grid.n,):
        return f'{s.x_a.size} analysis and {s.variance.size} variance values for {s.grid.n} cells'
    try:
        s.grid.cell_of(s.xy[:, 0], s.xy[:, 1])
    except ValueError as e:
        return f'a drone off the map: {e}'
    return None


def _value_problem(s: StateIn) -> str | None:
    for name, v in (('analysis', s.x_a), ('variance', s.variance), ('budget', s.budgets)):
        if not np.all(np.isfinite(v)):
            return f'{np.count_nonzero(~np.isfinite(v))} {name} values not finite'
        if name != 'analysis' and np.any(v < 0):
            return f'{name} below 0: {v[v < 0][:3].tolist()}'
    if bool(s.done) == bool(s.active.any()):
        return f'done {s.done} with {np.count_nonzero(s.active)} of {s.active.size} drones active'
    return None
