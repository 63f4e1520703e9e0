"""A mission's definition, shared by the in-process env and the ROS nodes: the fleet, the
background and how it was made, the reward scheme, and the per-episode random choices."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from smog_drone_sim.background import DEFAULT_DELTA, BackgroundParams, make_background
from smog_drone_sim.plume import Scenario

from .assimilation import AssimilationConfig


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

    def background_params(self) -> BackgroundParams:
        return BackgroundParams(alpha=self.alpha, delta=self.delta, bias=self.bias, K=self.K)

    def assimilation_config(self) -> AssimilationConfig:
        return AssimilationConfig(alpha=self.alpha, delta=self.delta, v0=self.v0,
                                  bias=self.bias, scheme=self.scheme)


def drone_ids(n_drones: int) -> list[str]:
    return [f'drone_{i}' for i in range(n_drones)]


def mission_background(scenario: Scenario, config: MissionConfig) -> np.ndarray:
    """x_b of a mission: the scenario's truth perturbed as config says (deterministic)."""
    return make_background(scenario.truth, scenario.grid, config.background_params(),
                           seed=config.seed)


def random_start_cells(rng: np.random.Generator, n_cells: int, n_drones: int) -> np.ndarray:
    """Distinct random start cells for an episode (paper: new random starts per episode)."""
    return rng.choice(n_cells, n_drones, replace=False).astype(np.int64)
