"""The simulated drone node's parameters (declared from here; see smog_common.params)."""
from __future__ import annotations

from dataclasses import dataclass

from smog_common.mission import MissionConfig
from smog_common.params import param

_M = MissionConfig()


@dataclass(frozen=True)
class DroneParams:
    drone_id: str = param('', '"" = the last namespace component, e.g. drone_0')
    scenario: str = param('', 'the truth field it senses: "" = FFT07 trial-28 surrogate, '
                          'else a field file (CSV x_m,y_m,ppm or .npz)')
    speed: float = param(_M.speed, 'm/s, constant flight speed V')
    hover_s: float = param(_M.hover, 's hovering to sense after each move')
    time_scale: float = param(0.0, '0 = as fast as possible, 1 = real time, 0.1 = ten times '
                              'faster')
    sensor_noise_std: float = param(_M.sensor_noise, 'ppm (the paper: negligible); BLUE\'s v0 '
                                    'should be its square')
    seed: int = param(_M.seed, 'the mission seed: drone i draws noise stream i of it')
    altitude_m: float = param(2.0, 'sensing height reported in positions (FFT07 detectors: 2 m)')
    status_period_s: float = param(0.5, 'heartbeat period on <ns>/status')

    def __post_init__(self):
        if not (self.time_scale >= 0 and self.status_period_s > 0):
            raise ValueError(f'need time_scale >= 0 and status_period_s > 0, got '
                             f'{self.time_scale} and {self.status_period_s}')
