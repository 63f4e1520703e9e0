"""The assimilator node's parameters (declared from here; see smog_common.params)."""
from __future__ import annotations

from dataclasses import dataclass

from smog_common.mission import GRID_DOCS, MissionConfig
from smog_common.params import param, require
from smog_common.secure import KEYSTORE_DOC, SECURITY_DOC

from .schedule import ScheduleConfig

_M = MissionConfig()


@dataclass(frozen=True)
class AssimilatorParams:
    n_drones: int = param(_M.n_drones, 'fleet size; drones are drone_0 ...')
    budgets: tuple = param((float(_M.budgets),), 'm of flight per drone: one value for all, '
                           'or one per drone')
    episodes: int = param(1, 'episodes to run, then exit 0 (0 = no limit); training '
                          'episodes when eval_every > 0; ignored when steps is set')
    steps: int = param(0, 'stop once this many training slots are done (0 = by episodes)')
    eval_every: int = param(0, 'online training: an evaluation block every this many '
                            'training steps, and first and last (0 = no evaluation)')
    eval_episodes: int = param(10, 'episodes per evaluation block (held-out start cells)')
    eval_seed: int = param(0, 'evaluation episodes start as SmogParallelEnv.reset(seed=s), '
                           's = eval_seed, eval_seed + 1, ...')
    run_dir: str = param('', 'write the learning curve (curve.csv, curve.png) and the '
                         'parameters here ("" = nowhere)')
    seed: int = param(_M.seed, 'background seed and random start cells (the stream of '
                      'SmogParallelEnv.reset(seed))')
    start_cells: tuple = param((-1,), '[-1] = random distinct cells each episode; else one '
                               'cell per drone')
    fields: str = param('sim', 'provider of x_b and the truth (entry point group smog.fields; '
                        'sim = the simulator)')
    scenario: str = param('', 'truth field: "" = FFT07 trial-28 surrogate, fft07:wind_from=DEG, '
                          'plume:train|heldout:K (benchmark family), or a CSV/npz field file')
    background: str = param('', 'x_b: "" = made from the scenario (alpha, delta, bias, K, '
                            'seed), else a field file')
    next_scenario: str = param('', 'a changed plume: from episode switch_episode on, the truth '
                               'and the x_b made from it ("" = none)')
    switch_episode: int = param(0, 'the first episode of next_scenario')
    grid_width: int = param(_M.grid_width, GRID_DOCS['grid_width'])
    grid_height: int = param(_M.grid_height, GRID_DOCS['grid_height'])
    resolution: float = param(_M.resolution, GRID_DOCS['resolution'])
    alpha: float = param(_M.alpha, 'background-error slope: sigma = alpha x_b (BLUE and '
                         'generated backgrounds)')
    delta: float = param(_M.delta, '1/m, error correlation exp(-delta d): 0.50 between 50 m '
                         'neighbours')
    bias: str = param(_M.bias, "the background's error sign the DA reward assumes: over, "
                      'under, none')
    K: int = param(_M.K, 'simulations averaged into a generated background')
    v0: float = param(_M.v0, 'observation-error variance, ppm^2')
    scheme: str = param(_M.scheme, 'equal_split, difference, gt_equal_split, gt_difference '
                        '(GT = uses the truth)')
    silence_s: float = param(10.0, 'a drone not heard of (observation or status) for this '
                             'long is marked lost')
    slot_timeout_s: float = param(120.0, 'a drone that has not reported this long after its '
                                  'slot opened (heartbeats or not) is skipped for the slot: '
                                  'longer than the longest flight plus hover')
    max_missed: int = param(3, 'a drone skipped this many slots in a row is lost for the '
                            'episode')
    ppm_max: float = param(1e4, 'readings above this are refused as implausible: the '
                           "sensor's range, ppm")
    max_ppm_per_m: float = param(100.0, 'readings changing faster than this between a '
                                 "drone's two cells are refused as implausible, ppm/m "
                                 '(0 = no limit; the steepest benchmark plume: 9.9)')
    security: bool = param(True, SECURITY_DOC)
    keystore: str = param('', KEYSTORE_DOC)
    resend_s: float = param(1.0, 'while a slot waits, publish the background, the episode '
                            'start and the last state again this often (at-least-once); 0 = '
                            'never')
    journal: str = param('', 'append every accepted observation and decision here (fsync per '
                         'slot); a restarted assimilator rebuilds its state from it ("" = '
                         'none)')
    altitude_m: float = param(2.0, 'z of published positions and maps')
    diagnostics_period_s: float = param(1.0, 'period of /diagnostics')
    linger_s: float = param(1.0, 'after the last episode, keep publishing this long, then exit')
    summary_path: str = param('', 'write the per-episode summaries as JSON here')
    viewers: int = param(0, 'extra global-state subscribers (recorders, viewers) episode 0 '
                         'waits for')
    startup_timeout_s: float = param(60.0, 'episode 0 starts after this long even if the '
                                     'fleet is incomplete (with a warning); recovered from '
                                     'the journal, silence is judged once the whole fleet '
                                     'is heard or this long after the start')

    def __post_init__(self):
        require(self, at_least_0=('episodes', 'steps', 'eval_every', 'eval_seed', 'seed',
                                  'switch_episode', 'max_ppm_per_m', 'resend_s', 'linger_s',
                                  'viewers'),
                above_0=('eval_episodes', 'silence_s', 'slot_timeout_s', 'max_missed', 'ppm_max',
                         'diagnostics_period_s', 'startup_timeout_s'))
        self.mission()   # the mission's own ranges: alpha, delta, budgets, ...
        if self.start_cells != (-1,) and len(self.start_cells) != self.n_drones:
            raise ValueError(f'start_cells: [-1] or one cell per drone ({self.n_drones}), got '
                             f'{list(self.start_cells)}')

    def schedule(self) -> ScheduleConfig:
        return ScheduleConfig(episodes=self.episodes, steps=self.steps,
                              eval_every=self.eval_every, eval_episodes=self.eval_episodes,
                              eval_seed=self.eval_seed)

    def mission(self) -> MissionConfig:
        budgets = self.budgets if len(self.budgets) > 1 else self.budgets[0]
        return MissionConfig(n_drones=self.n_drones, budgets=budgets, alpha=self.alpha,
                             delta=self.delta, bias=self.bias, K=self.K, v0=self.v0,
                             scheme=self.scheme, seed=self.seed, grid_width=self.grid_width,
                             grid_height=self.grid_height, resolution=self.resolution)
