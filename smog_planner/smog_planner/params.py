"""The policy node's parameters (declared from here; see smog_common.params)."""
from __future__ import annotations

from dataclasses import dataclass

from smog_common.mission import MissionConfig
from smog_common.params import param

_M = MissionConfig()

# Which node parameters each mode's policy takes.
MODE_PARAMS = {'random': ('seed',), 'lawnmower': ('seed',),
               'greedy_variance': ('alpha', 'delta', 'v0'),
               'greedy_variance_per_m': ('alpha', 'delta', 'v0'),
               'greedy': ('checkpoint', 'device', 'epsilon', 'seed')}


@dataclass(frozen=True)
class PolicyParams:
    drone_id: str = param('', '"" = the last namespace component')
    mode: str = param('greedy_variance', 'greedy (C51 from checkpoint), random, lawnmower, '
                      'greedy_variance, greedy_variance_per_m (variance reduction per metre)')
    checkpoint: str = param('', 'C51 checkpoint file, required by mode greedy')
    seed: int = param(_M.seed, 'the mission seed: joint random choices are drawn from '
                      '(seed, episode, step)')
    epsilon: float = param(0.0, 'exploration of the greedy policy')
    alpha: float = param(_M.alpha, "greedy_variance*: the BLUE model the assimilator uses")
    delta: float = param(_M.delta, 'greedy_variance*: correlation decay, 1/m')
    v0: float = param(_M.v0, 'greedy_variance*: observation-error variance, ppm^2')
    device: str = param('cpu', 'cpu or cuda')

    def policy_kwargs(self) -> dict:
        return {k: getattr(self, k) for k in MODE_PARAMS.get(self.mode, ())}
