"""A mission's definition, shared by the in-process env and every node: the fleet, how the
background was made and what BLUE assumes of it, the reward scheme, and the per-episode
random choices. The one source of the mission's defaults."""
from __future__ import annotations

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

    def budget_array(self) -> np.ndarray:
        b = np.broadcast_to(np.asarray(self.budgets, dtype=np.float64), (self.n_drones,))
        return b.copy()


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
