"""The simulator's mission fields: a scenario's truth x^t and the background x_b made from it.

Registered as the `sim` provider of the smog.fields entry points (smog_common.mission), which
is how the assimilator node gets its maps; the in-process env calls it directly.
"""
from __future__ import annotations

import numpy as np

from smog_common.mission import MissionConfig, MissionFields

from .background import BackgroundParams, make_background
from .plume import Scenario, scenario_from


def background_params(config: MissionConfig) -> BackgroundParams:
    return BackgroundParams(alpha=config.alpha, delta=config.delta, bias=config.bias, K=config.K)


def mission_background(scenario: Scenario, config: MissionConfig) -> np.ndarray:
    """x_b of a mission: the scenario's truth perturbed as config says (deterministic)."""
    return make_background(scenario.truth, scenario.grid, background_params(config),
                           seed=config.seed)


def mission_fields(config: MissionConfig, scenario: str = '',
                   background: str = '') -> MissionFields:
    """scenario: '' for the FFT07 surrogate, else a spec of plume.scenario_from (the truth),
    on the mission's grid (a field file must be on it). background: '' to make x_b from the
    truth as the env does, else a field file (a real model run) on the same grid."""
    s = scenario_from(scenario, config.grid)
    x_b = mission_background(s, config) if not background else \
        scenario_from(background, config.grid).truth
    return MissionFields(s.grid, x_b, s.truth)
