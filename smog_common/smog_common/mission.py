"""A mission's definition, shared by the in-process env and every node: the fleet, how the
background was made and what BLUE assumes of it, the reward scheme, and the per-episode
random choices. The one source of the mission's defaults."""
from __future__ import annotations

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

    def budget_array(self) -> np.ndarray:
        b = np.broadcast_to(np.asarray(self.budgets, dtype=np.float64), (self.n_drones,))
        return b.copy()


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
