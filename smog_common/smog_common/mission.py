"""A mission's definition, shared by the in-process env and every node: the fleet, how the
background was made and what BLUE assumes of it, the reward scheme, and the per-episode
random choices. The one source of the mission's defaults."""
from __future__ import annotations

import argparse
import math
import numbers
from collections.abc import Callable
from dataclasses import dataclass
from importlib.metadata import entry_points
from typing import Optional

import numpy as np

from .grid import Grid

# The background's error sign (paper sec. IV; the DA reward assumes 'over').
BIAS_MODES = ('over', 'under', 'none')
# Error correlation exp(-delta d) per metre: 50 m neighbours correlate at 0.50.
DEFAULT_DELTA = 0.014


@dataclass(frozen=True)
class MissionConfig:
    """Everything that defines a mission; the defaults are the paper's (Table I, V.C).

    budgets: B_max per drone (m), a scalar for all. alpha/delta/bias/K: how the background
    was made, and what BLUE assumes of it. scheme: credit assignment (see Assimilation).
    seed: the background's seed (one simulated map per mission, as in the paper).
    grid_width, grid_height, resolution: the mapped area, `grid` (the paper's 10 x 10
    detectors 50 m apart by default). Generated scenarios are made on it; a field file
    brings its own grid, which must be this one (check_grid).
    """

    n_drones: int = 3
    budgets: float | tuple = 2000.0
    alpha: float = 0.3
    delta: float = DEFAULT_DELTA
    bias: str = 'over'
    K: int = 1
    v0: float = 0.0
    scheme: str = 'difference'
    speed: float = 5.0
    hover: float = 5.0
    sensor_noise: float = 0.0
    seed: int = 0
    grid_width: int = 10
    grid_height: int = 10
    resolution: float = 50.0

    def __post_init__(self):
        # Every node and the env build one: a mission out of range is refused where it is
        # made, with the parameter's name (the launcher checks them before any node starts).
        if isinstance(self.n_drones, bool) or not isinstance(self.n_drones, numbers.Integral) \
                or self.n_drones < 1:
            raise ValueError(f'n_drones must be a whole number >= 1, got {self.n_drones!r}')
        budgets = np.atleast_1d(np.asarray(self.budgets, dtype=np.float64))
        if not np.all(np.isfinite(budgets) & (budgets > 0)):
            raise ValueError(f'budgets must be finite and > 0 m, got {self.budgets!r}')
        if budgets.size not in (1, self.n_drones):
            raise ValueError(f'budgets: one value or one per drone ({self.n_drones}), got '
                             f'{budgets.size}')
        _in_range('alpha', self.alpha, 0.0, 1.0, 'background-error std sigma = alpha x_b; the '
                  'paper studies 0.1-0.7')
        _in_range('delta', self.delta, 0.0, math.inf, '1/m, correlation exp(-delta d)')
        _in_range('speed', self.speed, 0.0, math.inf, 'm/s')
        for name in ('v0', 'hover', 'sensor_noise'):
            _in_range(name, getattr(self, name), 0.0, math.inf, '', low_open=False)
        if self.bias not in BIAS_MODES:
            raise ValueError(f'bias must be one of {", ".join(BIAS_MODES)}, got {self.bias!r}')
        if isinstance(self.K, bool) or not isinstance(self.K, numbers.Integral) or self.K < 1:
            raise ValueError(f'K (simulations averaged into x_b) must be >= 1, got {self.K!r}')
        for name in ('grid_width', 'grid_height'):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, numbers.Integral) or v < 1:
                raise ValueError(f'{name} must be a whole number of cells >= 1, got {v!r}')
        _in_range('resolution', self.resolution, 0.0, math.inf, 'm between cell centres')
        if self.n_drones > self.grid_width * self.grid_height:
            raise ValueError(f'n_drones ({self.n_drones}) must not exceed the grid\'s '
                             f'{self.grid_width * self.grid_height} cells (distinct start cells)')

    @property
    def grid(self) -> Grid:
        """The mission's grid: ENU origin (0, 0) at its south-west corner."""
        return Grid(int(self.grid_width), int(self.grid_height), float(self.resolution))

    def budget_array(self) -> np.ndarray:
        b = np.broadcast_to(np.asarray(self.budgets, dtype=np.float64), (self.n_drones,))
        return b.copy()


def check_grid(grid: Grid, mission: Grid, what: str) -> None:
    """Refuse `what` (a field: its name) on another grid than the mission's: the same width,
    height and resolution (a field file may keep its own origin, e.g. UTM metres). 1 mm of
    spacing is the same: what a CSV field's grid lines may be off by (plume.load_field)."""
    if (grid.width, grid.height) != (mission.width, mission.height) or \
            not math.isclose(grid.resolution, mission.resolution, rel_tol=1e-9, abs_tol=1e-3):
        raise ValueError(f"{what} is on a grid of {grid.describe()}; the mission's is "
                         f'{mission.describe()} (set grid_width, grid_height and resolution '
                         f"to the file's)")


def mission_grid(params) -> Grid:
    """The grid of a node's parameters grid_width, grid_height, resolution, refused out of
    range as MissionConfig refuses it (with the parameter's name)."""
    return MissionConfig(n_drones=1, grid_width=params.grid_width,
                         grid_height=params.grid_height, resolution=params.resolution).grid


def grid_size(text: str) -> tuple[int, int]:
    """(width, height) of a command line's --grid WIDTHxHEIGHT (argparse type: '20x15')."""
    w, sep, h = text.strip().lower().partition('x')
    try:
        size = (int(w), int(h))
        if not sep or min(size) < 1:
            raise ValueError
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected WIDTHxHEIGHT, whole numbers of cells >= 1 '
                                         f'(e.g. 20x15), got {text!r}') from None
    return size


# The grid parameters' docs, shared by every node that takes them.
GRID_DOCS = {
    'grid_width': "cells of the mission's grid west to east (a field file's grid must be it)",
    'grid_height': "cells of the mission's grid south to north",
    'resolution': 'm between neighbouring cell centres (the cell size)',
}


def _in_range(name, value, low, high, why, low_open=True):
    ok = not isinstance(value, bool) and isinstance(value, numbers.Real) and \
        math.isfinite(value) and (value > low if low_open else value >= low) and value <= high
    if not ok:
        span = f'in {"(" if low_open else "["}{low:g}, {high:g}]' if high < math.inf else \
            f'{">" if low_open else ">="} {low:g}'
        raise ValueError(f'{name} must be {span}, got {value!r}' + (f' ({why})' if why else ''))


def drone_ids(n_drones: int) -> list[str]:
    return [f'drone_{i}' for i in range(n_drones)]


def scenario_of_episode(episode: int, scenario: str, next_scenario: str = '',
                        switch_episode: int = 0) -> str:
    """The scenario (a node's `scenario` spec) in force in an episode: `scenario`, then, if
    next_scenario is given, next_scenario from episode switch_episode on. The one rule the
    assimilator and the simulated drones follow, so that the plume changes for all of them
    between the same two episodes."""
    return next_scenario if next_scenario and episode >= switch_episode else scenario


def random_start_cells(rng: np.random.Generator, n_cells: int, n_drones: int) -> np.ndarray:
    """Distinct random start cells for an episode (paper: new random starts per episode)."""
    return rng.choice(n_cells, n_drones, replace=False).astype(np.int64)


@dataclass(frozen=True)
class MissionFields:
    """The maps a mission starts from: x_b (a dispersion-model run) and, where one exists,
    the truth x^t (simulation only: for MAE reports and the GT baselines)."""

    grid: Grid
    x_b: np.ndarray
    truth: Optional[np.ndarray] = None


# Providers of MissionFields, by name: Python entry points, so that a user's dispersion model
# can stand in for the simulator's without the assimilator importing either.
FIELDS_GROUP = 'smog.fields'
FieldsProvider = Callable[[MissionConfig, str, str], MissionFields]


def fields_provider(name: str) -> FieldsProvider:
    """The provider registered as `name` in the smog.fields entry-point group."""
    found = {ep.name: ep for ep in entry_points(group=FIELDS_GROUP)}
    if name not in found:
        raise ValueError(f'no fields provider {name!r} (installed: {sorted(found) or "none"}; '
                         f"a package registers one under the entry-point group '{FIELDS_GROUP}')")
    return found[name].load()
