"""What the experiments fly: the missions (Setting), how big a run is (Preset), the methods
and the command table.

Its own module because run.py (which runs the jobs) and report.py
(which writes them up) both read it: the runner imports the report, never the other way.
"""
from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass

from smog_common.grid import Grid
from smog_common.mission import MissionConfig

from ..learning.train_config import CELLS_C51

NOISE_PPM = 1.0
_M = MissionConfig()
_GRID_FIELDS = ('grid_width', 'grid_height', 'resolution')
PLANNERS = ('random', 'lawnmower', 'greedy_variance', 'greedy_variance_per_m')
REFERENCE = 'greedy_variance_per_m'   # the best classical planner: what a learner must beat
LOOKAHEAD = 'rollout_variance'        # the look-ahead planner: what it must beat next
#: the committed DA-IQL-Cells checkpoint (train_config preset 'cells'), method 'shipped'
_PACKAGE_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.realpath(__file__))))
SHIPPED = os.path.join(_PACKAGE_ROOT, 'checkpoints', 'da-iql-cells-3x2000.pt')


@dataclass(frozen=True)
class Learned:
    """A learned method: reward scheme, network and schedule ('preset': the preset's C51,
    the paper's Table I in `paper`; 'cells': train_config.CELLS_C51), reward normalisation,
    and whether it trains at all (untrained: the initial weights, a reference)."""

    scheme: str
    c51: str = 'preset'
    reward_norm: bool = False
    trained: bool = True

    def steps(self, preset: Preset) -> int:
        return 0 if not self.trained else (preset.steps if self.c51 == 'preset'
                                           else preset.cells_steps)

    def c51_overrides(self, preset: Preset) -> dict:
        if self.c51 == 'preset':
            return dict(preset.c51)
        cells = dict(CELLS_C51)
        if self.c51 == 'cells':
            return cells
        # 'paper_net': the paper's network and input with the cells schedule
        return {k: v for k, v in cells.items() if k != 'cell_features'}


LEARNED = {
    'DA-IQL-Diff': Learned('difference'),
    'DA-IQL-DiffBounded': Learned('difference_bounded'),
    'DA-IQL-Equal': Learned('equal_split'),
    'GT-IQL-Diff': Learned('gt_difference'),
    'GT-IQL-Equal': Learned('gt_equal_split'),
    # the improved learner and its ablations
    'DA-IQL-Cells': Learned('difference_bounded', 'cells', reward_norm=True),
    'Cells-literal-diff': Learned('difference', 'cells', reward_norm=True),
    'Cells-no-norm': Learned('difference_bounded', 'cells'),
    'Cells-untrained': Learned('difference_bounded', 'cells', reward_norm=True, trained=False),
    'PaperNet-tuned': Learned('difference_bounded', 'paper_net', reward_norm=True),
}
PAPER_METHODS = ('DA-IQL-Diff', 'DA-IQL-Equal', 'GT-IQL-Diff', 'GT-IQL-Equal')
#: the paper's Table II: final MAE(x_a) in ppm, mean +- its 95 % half-width, per alpha
#: (3 drones, 2000 m, 5 runs of 1e5 steps), beside our rows in `table` and `protocol`
PAPER_TABLE_II = {
    'DA-IQL-Diff': {0.1: (0.119, 0.047), 0.3: (0.139, 0.020), 0.5: (0.522, 0.495),
                    0.7: (0.615, 0.236)},
    'DA-IQL-Equal': {0.1: (0.193, 0.127), 0.3: (0.291, 0.187), 0.5: (0.987, 0.927),
                     0.7: (1.166, 0.120)},
    'GT-IQL-Diff': {0.1: (0.079, 0.032), 0.3: (0.132, 0.023), 0.5: (0.452, 0.177),
                    0.7: (0.484, 0.163)},
    'GT-IQL-Equal': {0.1: (0.083, 0.030), 0.3: (0.135, 0.007), 0.5: (0.558, 0.139),
                     0.7: (0.492, 0.287)},
    'random': {0.1: (0.322, 0.105), 0.3: (1.283, 0.235), 0.5: (2.420, 1.195),
               0.7: (5.945, 1.841)},
}


@dataclass(frozen=True)
class Distilled:
    """A method distilled from rollout_variance into a cell-feature C51 (learning/distill.py):
    preset.distill_episodes episodes in all, split evenly over the teacher's iteration and
    `dagger` student iterations (0: behaviour cloning on the teacher's states only), with
    the teacher's 'soft' or 'onehot' target, `epochs` over the aggregate per iteration."""

    dagger: int = 9
    target: str = 'soft'
    epochs: int = 6

    def overrides(self, preset: Preset) -> dict:
        return dict(episodes=max(preset.distill_episodes // (self.dagger + 1), 1),
                    dagger=self.dagger, target=self.target, epochs=self.epochs)


DISTILLED = {
    'DA-IQL-Distill': Distilled(),
    # about as many gradient steps as DAgger's 10 iterations over a growing aggregate
    'Distill-BC': Distilled(dagger=0, epochs=30),
    'Distill-onehot': Distilled(target='onehot'),
}
ABLATIONS = ('DA-IQL-Cells', 'Cells-literal-diff', 'Cells-no-norm', 'Cells-untrained',
             'PaperNet-tuned')


@dataclass(frozen=True)
class Setting:
    """One mission of a benchmark: fleet, budget, background error, sensor, plumes."""

    name: str
    n_drones: int = _M.n_drones
    budget: float = float(_M.budgets)
    alpha: float = _M.alpha
    noise: float = _M.sensor_noise      # sensor noise std (ppm); BLUE's v0 = noise^2
    plumes: str = 'fft07'       # 'fft07' | 'family'
    grid_width: int = _M.grid_width     # the mission's grid (--grid, --resolution)
    grid_height: int = _M.grid_height
    resolution: float = _M.resolution

    def mission(self, scheme: str = _M.scheme) -> MissionConfig:
        return MissionConfig(n_drones=self.n_drones, budgets=self.budget, alpha=self.alpha,
                             sensor_noise=self.noise, v0=self.noise ** 2, scheme=scheme,
                             grid_width=self.grid_width, grid_height=self.grid_height,
                             resolution=self.resolution)

    def params(self) -> dict:
        """The setting as its jobs store it: the grid only where it is not the default, so
        that results stored before the grid was chosen still resume (sweep.run_jobs)."""
        return {k: v for k, v in dataclasses.asdict(self).items()
                if k not in _GRID_FIELDS or v != getattr(_M, k)}

    @property
    def plume_sets(self) -> tuple[str, ...]:
        return ('fft07',) if self.plumes == 'fft07' else ('train', 'heldout')


@dataclass(frozen=True)
class Preset:
    """How big a run is. quick: what the 2-core development machine finishes in under 45
    minutes for all commands (named in every output); paper: the paper's protocol (1e5
    steps, 5 runs, Table I C51). seeds: replicates, claim_seeds: of the commands behind the
    improved learner's claim (hard, ablations); steps: training steps of the paper's
    learners; cells_steps: of DA-IQL-Cells and its ablations, which converge in about 1e4;
    bench_episodes: evaluation episodes per seed of BENCH_COMMANDS (paired over 100+);
    distill_episodes: episodes a distilled method flies in all (teacher and student)."""

    name: str
    seeds: int
    claim_seeds: int
    steps: int
    cells_steps: int
    eval_episodes: int
    eval_every: int             # curves only
    c51: dict
    bench_episodes: int
    distill_episodes: int = 600

    def replace(self, **changes) -> Preset:
        return dataclasses.replace(self, **changes)


EXPERIMENT_PRESETS = {
    'quick': Preset('quick', seeds=2, claim_seeds=3, steps=1500, cells_steps=6000,
                    eval_episodes=8, eval_every=250,
                    c51=dict(batch_size=64, buffer_capacity=20_000, learning_starts=500,
                             lr=1e-4), bench_episodes=60,
                    distill_episodes=600),
    'paper': Preset('paper', seeds=5, claim_seeds=5, steps=100_000, cells_steps=30_000,
                    eval_episodes=10, eval_every=1000, c51={}, bench_episodes=100,
                    distill_episodes=3000),
}
CLAIM_COMMANDS = ('hard', 'ablations')
BENCH_COMMANDS = ('planners', 'distill')


def _table_settings() -> list[Setting]:
    return [Setting(f'paper-3x2000-a{a}', alpha=a) for a in (0.1, 0.3, 0.5, 0.7)]


def _budget_settings() -> list[Setting]:
    return [Setting(f'paper-2x{b}', n_drones=2, budget=float(b)) for b in (1000, 2000, 3000, 4000)]


def _hard_settings() -> list[Setting]:
    return [Setting(f'hard-{n}x{b}-noise', n_drones=n, budget=float(b), noise=NOISE_PPM,
                    plumes='family') for n in (2, 3) for b in (500, 1000)]


def _bench_settings() -> list[Setting]:
    # Budgets at which greedy per metre still leaves 10-25 % of the error, and the default
    # mission (3 x 2000 m), where every decent planner is below 0.03 (saturated): the
    # default planner is chosen there, the planners told apart on the others.
    return ([Setting(f'hard-{n}x500-noise', n_drones=n, budget=500.0, noise=NOISE_PPM,
                     plumes='family') for n in (3, 2)]
            + [Setting(f'paper-3x{b}', budget=float(b)) for b in (500, 700)]
            + [Setting('default-3x2000')])


COMMANDS = {
    # command: (settings, methods)
    'table': (_table_settings, PLANNERS + PAPER_METHODS + ('DA-IQL-DiffBounded',
                                                           'DA-IQL-Cells')),
    'budgets': (_budget_settings, PLANNERS + PAPER_METHODS),
    'hard': (_hard_settings, PLANNERS + ('DA-IQL-Diff', 'DA-IQL-Cells')),
    'planners': (_bench_settings, PLANNERS + (LOOKAHEAD, 'DA-IQL-Distill')),
    # the distillation's choices: DAgger vs behaviour cloning, soft vs one-hot targets, on
    # the tight budgets of both plume kinds
    'distill': (lambda: [s for s in _bench_settings() if s.name in ('hard-3x500-noise',
                                                                     'paper-3x500')],
                (REFERENCE, LOOKAHEAD) + tuple(DISTILLED)),
    'ablations': (lambda: [s for s in _hard_settings() if s.name == 'hard-3x500-noise'],
                  ('greedy_variance_per_m',) + ABLATIONS),
    # the paper's own protocol for its headline cell (Table II, alpha 0.3): with `--preset
    # paper` 5 runs of 1e5 steps of the paper's C51, the same jobs as `table`'s there
    'protocol': (lambda: [s for s in _table_settings() if s.alpha == 0.3],
                 ('random', REFERENCE, 'DA-IQL-Diff')),
    'curves': (lambda: [Setting(f'curve-{n}x2000', n_drones=n) for n in (1, 2)],
               PAPER_METHODS),
    # the shipped checkpoint on the default mission and on the family with its fleet
    'shipped': (lambda: [Setting('default-3x2000'), Setting('default-3x2000-family',
                                                            plumes='family')],
                PLANNERS + ('shipped',)),
}


def settings_of(command: str, grid: Grid | None = None) -> list[Setting]:
    """A command's settings on `grid` (None or the default grid: as committed results name
    them; another: on it, each name ending in -grid<W>x<H>r<resolution>)."""
    settings, tag = COMMANDS[command][0](), grid_tag(grid)
    if not tag:
        return settings
    return [dataclasses.replace(s, name=s.name + tag, grid_width=grid.width,
                                grid_height=grid.height, resolution=grid.resolution)
            for s in settings]


def grid_tag(grid: Grid | None) -> str:
    """'' for the default grid, else what names its settings and output folder."""
    return '' if grid is None or grid == _M.grid else \
        f'-grid{grid.width}x{grid.height}r{grid.resolution:g}'


def seeds_of(command: str, preset: Preset) -> int:
    """A command's replicates: more for the commands behind the improved learner's claim."""
    return preset.claim_seeds if command in CLAIM_COMMANDS else preset.seeds


def episodes_per_seed(command: str, preset: Preset) -> int:
    return preset.bench_episodes if command in BENCH_COMMANDS else preset.eval_episodes
