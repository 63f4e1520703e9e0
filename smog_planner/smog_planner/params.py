"""The policy node's parameters (declared from here; see smog_common.params)."""
from __future__ import annotations

from dataclasses import dataclass

from smog_common.mission import GRID_DOCS, MissionConfig, mission_grid
from smog_common.params import param, require
from smog_common.secure import KEYSTORE_DOC, SECURITY_DOC

_M = MissionConfig()

# Which node parameters each mode's policy takes.
MODE_PARAMS = {'random': ('seed',), 'lawnmower': ('seed',),
               'greedy_variance': ('alpha', 'delta', 'v0'),
               'greedy_variance_per_m': ('alpha', 'delta', 'v0'),
               'rollout_variance': ('alpha', 'delta', 'v0', 'horizon', 'candidates'),
               'greedy': ('checkpoint', 'device', 'epsilon', 'seed', 'n_drones')}
# mode 'train' (online.py) is no policy of policies.py: the node builds its learner itself.
MODES = (*MODE_PARAMS, 'train')


@dataclass(frozen=True)
class PolicyParams:
    drone_id: str = param('', '"" = the last namespace component')
    mode: str = param('greedy_variance_per_m', 'greedy_variance_per_m (variance reduction per '
                      'metre, the best on the default mission: docs/results), rollout_variance '
                      '(greedy per metre looking ahead, rollout.py), greedy (C51 from '
                      'checkpoint), random, lawnmower, greedy_variance, train (online C51 '
                      'training, online.py)')
    checkpoint: str = param('', 'C51 checkpoint file, required by mode greedy')
    n_drones: int = param(_M.n_drones, "the mission's fleet size: mode greedy refuses at "
                          'start a checkpoint made for another (0 = not checked)')
    # The policies plan on the grid of the states they get; these check a checkpoint at start.
    grid_width: int = param(_M.grid_width, GRID_DOCS['grid_width'] + ': mode greedy refuses '
                            'at start a fixed-action checkpoint made for another grid')
    grid_height: int = param(_M.grid_height, GRID_DOCS['grid_height'])
    resolution: float = param(_M.resolution, GRID_DOCS['resolution'])
    seed: int = param(_M.seed, 'the mission seed: joint random choices are drawn from '
                      '(seed, episode, step)')
    epsilon: float = param(0.0, 'exploration of the greedy policy')
    alpha: float = param(_M.alpha, "greedy_variance*: the BLUE model the assimilator uses")
    delta: float = param(_M.delta, 'greedy_variance*: correlation decay, 1/m')
    v0: float = param(_M.v0, 'greedy_variance*: observation-error variance, ppm^2')
    horizon: int = param(10, 'rollout_variance: slots each simulated future lasts, this one '
                         'included (0 = until every budget is spent)')
    candidates: int = param(16, "rollout_variance: a drone's moves scored by rollout, its best "
                            "by greedy per metre's score (0 = every legal move)")
    device: str = param('cpu', 'cpu or cuda')
    preset: str = param('quick', 'train: the C51 settings of this offline-trainer preset '
                        '(quick, paper, cells, cells_quick: drones choose in turn, from '
                        'their teammates\' waypoints)')
    run_dir: str = param('', 'train: checkpoints go to <run_dir>/<drone_id>/, TensorBoard '
                         'scalars to <run_dir>/tb/<drone_id>; a restarted node resumes there')
    checkpoint_every: int = param(1000, 'train: env steps between checkpoints (also one '
                                  'before every evaluation block)')
    init_checkpoint: str = param('', 'train: start from this C51 checkpoint (its row for this '
                                 'drone) instead of fresh weights')
    budget: float = param(float(_M.budgets), "train: the mission's budget per drone, m (the "
                          'support of the atoms for GT rewards)')
    bias: str = param(_M.bias, "train: the assimilator's bias (the support of the atoms)")
    scheme: str = param(_M.scheme, "train: the assimilator's reward scheme (the support)")
    threads: int = param(1, 'train: torch intra-op threads')
    security: bool = param(True, SECURITY_DOC)
    keystore: str = param('', KEYSTORE_DOC)
    resend_s: float = param(1.0, 's between re-sends of the latest waypoint until a newer '
                            'state is accepted (at-least-once delivery); 0 = never re-send')
    max_cells: int = param(1_000_000, 'the largest map accepted before the grid is known (a '
                           'bigger message is refused unread); then the grid bounds them')

    def __post_init__(self):
        # (A policy's own arguments, the checkpoint's fit included, are make_policy's to judge.)
        if self.mode not in MODES:
            raise ValueError(f'mode {self.mode!r} is no mode: use one of {", ".join(MODES)}')
        require(self, at_least_0=('seed', 'resend_s', 'checkpoint_every', 'n_drones', 'horizon',
                                  'candidates'),
                above_0=('threads', 'max_cells'))
        self.mission(1)   # the mission's own ranges: alpha, delta, the budget, the grid, ...

    def mission(self, n_drones: int) -> MissionConfig:
        return MissionConfig(n_drones=n_drones, budgets=self.budget, alpha=self.alpha,
                             delta=self.delta, bias=self.bias, v0=self.v0, scheme=self.scheme,
                             seed=self.seed, grid_width=self.grid_width,
                             grid_height=self.grid_height, resolution=self.resolution)

    def fit(self, policy):
        """The policy (make_policy's for this mode) on the mission's grid: a learned one is
        fitted to it (BatchedC51.fit_grid; a fixed-action checkpoint for another grid is
        refused, CheckpointError). The node and the launcher's preflight both do this."""
        if self.mode == 'greedy':
            policy.learner.fit_grid(mission_grid(self), self.checkpoint)
        return policy

    def policy_kwargs(self) -> dict:
        return {k: getattr(self, k) for k in MODE_PARAMS.get(self.mode, ())}
