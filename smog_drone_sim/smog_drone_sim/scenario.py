"""The simulator's mission fields: a scenario's truth x^t and the background x_b made from it.

Registered as the `sim` provider of the smog.fields entry points (smog_common.mission), which
is how the assimilator node gets its maps; the in-process env calls it directly.

`scenario_from` reads the `scenario` spec strings. It lives here, above plume.py and
family.py, because a spec may name either and family.py builds on plume.py.
"""
from __future__ import annotations

import numpy as np

from smog_common.grid import Grid
from smog_common.mission import MissionConfig, MissionFields, check_grid

from .background import BackgroundParams, make_background
from .family import family_plume, random_plume
from .plume import Scenario, fft07_surrogate, load_field


def scenario_from(spec: str, grid: Grid | None = None) -> Scenario:
    """A node's `scenario` parameter: '' or 'fft07' for the default surrogate,
    'fft07:wind_from=DEG' for it under another wind direction, 'plume:SEED',
    'plume:train:K' or 'plume:heldout:K' for a plume of the benchmark family (family.py),
    else a field file.

    grid: the mission's grid (MissionConfig.grid). The generated ones are made on it; a field
    file defines its own grid, and one that is not the mission's (width, height, resolution)
    is refused naming both (mission.check_grid). None: the default grid, any file's grid."""
    if spec in ('', 'fft07'):
        return fft07_surrogate(grid=grid)
    if spec.startswith('plume:'):
        parts = spec.split(':')[1:]
        try:
            if len(parts) == 1:
                return random_plume(int(parts[0]), grid)
            if len(parts) == 2:
                return family_plume(parts[0], int(parts[1]), grid)
            raise ValueError('too many fields')
        except ValueError as e:
            raise ValueError(f"scenario {spec!r}: {e} (expected 'plume:SEED' or "
                             f"'plume:train|heldout:K')") from None
    if spec.startswith('fft07:'):
        key, _, value = spec[len('fft07:'):].partition('=')
        try:
            if key != 'wind_from':
                raise ValueError(f'unknown setting {key!r}')
            return fft07_surrogate(float(value), grid)
        except ValueError as e:
            raise ValueError(f"scenario {spec!r}: {e} (expected 'fft07:wind_from=DEG')") from None
    loaded = load_field(spec)
    if grid is not None:
        check_grid(loaded.grid, grid, f'field file {spec}')
    return loaded


def background_params(config: MissionConfig) -> BackgroundParams:
    return BackgroundParams(alpha=config.alpha, delta=config.delta, bias=config.bias, K=config.K)


def mission_background(scenario: Scenario, config: MissionConfig) -> np.ndarray:
    """x_b of a mission: the scenario's truth perturbed as config says (deterministic)."""
    return make_background(scenario.truth, scenario.grid, background_params(config),
                           seed=config.seed)


def mission_fields(config: MissionConfig, scenario: str = '',
                   background: str = '') -> MissionFields:
    """scenario: '' for the FFT07 surrogate, else a spec of scenario_from (the truth),
    on the mission's grid (a field file must be on it). background: '' to make x_b from the
    truth as the env does, else a field file (a real model run) on the same grid."""
    s = scenario_from(scenario, config.grid)
    x_b = mission_background(s, config) if not background else \
        scenario_from(background, config.grid).truth
    return MissionFields(s.grid, x_b, s.truth)
