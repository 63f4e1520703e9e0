"""One episode of assimilation: the observation log, BLUE after every slot, the team reward
and its split. The in-process env and the assimilator node both run slots through this class,
so the two give the same numbers for the same readings.

Slot protocol (docs/architecture.md): step 0 assimilates the readings at the start cells and has no
reward; every step t >= 1 adds the readings of the drones that moved in slot t, recomputes
x_a_t from all readings so far, and rewards the slot from x_a_{t-1} and x_a_t. "Recomputes" is
an update of x_a_{t-1}'s factorisation by the slot's readings (sequential.SequentialBlue), not
a re-solve: the same numbers to rounding at a fraction of the cost.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from smog_common.mission import MissionConfig

from . import credit
from .blue import BlueParams, newest_groups
from .credit import BIASES
from .sequential import SequentialBlue

SCHEMES = ('equal_split', 'difference', 'difference_bounded', 'gt_equal_split', 'gt_difference')
_M = MissionConfig()   # the mission's defaults


@dataclass(frozen=True)
class AssimilationConfig:
    """What the assimilator assumes about the background, and how it rewards.

    alpha, delta, v0: BLUE's background-error slope, correlation decay (1/m) and observation
    variance (paper IV); they should describe how x_b was made (smog_drone_sim.background).
    bias: the sign the DA team reward assumes for the background error (eq. 5).
    scheme: credit assignment: DA rewards need no truth (difference = eq. 6 read literally,
    difference_bounded = its bounded reading, see credit.difference_contributions); gt_* are
    the paper's unrealistic ground-truth baselines (eq. 10, 11). gamma: the
    difference-rewards factor (None = 1/N).
    """

    alpha: float = _M.alpha
    delta: float = _M.delta
    v0: float = _M.v0
    bias: str = _M.bias
    scheme: str = _M.scheme
    gamma: float | None = None

    def __post_init__(self):
        if self.scheme not in SCHEMES:
            raise ValueError(f'scheme must be one of {SCHEMES}, got {self.scheme!r}')
        if self.bias not in BIASES:
            raise ValueError(f'bias must be one of {BIASES}, got {self.bias!r}')
        BlueParams(alpha=self.alpha, delta=self.delta, v0=self.v0)  # validates the numbers

    @classmethod
    def from_mission(cls, m: MissionConfig) -> AssimilationConfig:
        return cls(alpha=m.alpha, delta=m.delta, v0=m.v0, bias=m.bias, scheme=m.scheme)

    @property
    def ground_truth(self) -> bool:
        return self.scheme.startswith('gt_')


@dataclass(frozen=True)
class SlotResult:
    """The outcome of one step: analysis, uncertainty and (for t >= 1) the rewards.

    team_reward is NaN and rewards are 0 at step 0. r_minus[i] is the team reward without
    drone i's reading of this slot (= team_reward for a drone that did not sense).
    """

    step: int
    x_a: np.ndarray
    variance: np.ndarray
    team_reward: float
    rewards: np.ndarray
    r_minus: np.ndarray
    sensed: np.ndarray
    mae_analysis: float | None = None


class Assimilation:
    """The readings of one episode and the BLUE analysis after each step."""

    def __init__(self, x_b, coords, n_drones: int,
                 config: AssimilationConfig = AssimilationConfig(), truth=None):
        self.x_b = np.asarray(x_b, dtype=np.float64)
        self.coords = np.asarray(coords, dtype=np.float64)
        if self.x_b.ndim != 1 or self.coords.shape != (self.x_b.size, 2):
            raise ValueError(f'x_b must be (n,) and coords (n, 2); got {self.x_b.shape} and '
                             f'{self.coords.shape}')
        if int(n_drones) < 1:
            raise ValueError(f'n_drones must be >= 1, got {n_drones!r}')
        if config.ground_truth and truth is None:
            raise ValueError(f'scheme {config.scheme!r} rewards with the ground truth: pass truth')
        self.truth = None if truth is None else np.asarray(truth, dtype=np.float64)
        if self.truth is not None and self.truth.shape != self.x_b.shape:
            raise ValueError(f'truth must have the shape of x_b {self.x_b.shape}')
        self.n_drones = int(n_drones)
        self.config = config
        self.params = BlueParams(alpha=config.alpha, delta=config.delta, v0=config.v0)
        self._seq = SequentialBlue(self.x_b, self.coords, self.params)
        self.mae_background = (None if self.truth is None
                               else float(np.mean(np.abs(self.truth - self.x_b))))
        self.reset()

    def reset(self) -> None:
        self._cells: list[np.ndarray] = []
        self._ppm: list[np.ndarray] = []
        self._drone: list[np.ndarray] = []
        self.step = -1
        self.x_a = None
        self.result: SlotResult | None = None
        self._blue = self._seq.start()  # the BLUE of the readings so far

    @property
    def observed_cells(self) -> np.ndarray:
        """Every cell observed so far this episode, in order, with repeats."""
        return np.concatenate(self._cells) if self._cells else np.zeros(0, np.int64)

    def _mae(self, x):
        return None if self.truth is None else float(np.mean(np.abs(self.truth - x)))

    def _team_reward(self, x_a_prev, x_a):
        if self.config.ground_truth:
            return credit.gt_team_reward(self.truth, x_a, self.x_b)
        return credit.team_reward(x_a_prev, x_a, bias=self.config.bias)

    def assimilate(self, step: int, cells, ppm, sensed) -> SlotResult:
        """Add this step's readings and update BLUE to all readings of the episode.

        cells, ppm, sensed: (N,) per drone; drones with sensed False (landed, lost) add
        nothing and their cell/ppm entries are ignored. Steps come in order 0, 1, 2, ...
        """
        if step != self.step + 1:
            raise ValueError(f'step {step} out of order: the last assimilated step is {self.step}')
        sensed = np.asarray(sensed, dtype=bool).reshape(-1)
        cells = np.asarray(cells).reshape(-1)
        ppm = np.asarray(ppm, dtype=np.float64).reshape(-1)
        if not (sensed.size == cells.size == ppm.size == self.n_drones):
            raise ValueError(f'need {self.n_drones} cells, readings and sensed flags')
        idx = np.flatnonzero(sensed)
        # The log takes this step's readings only once BLUE has accepted them.
        log_cells = self._cells + [cells[idx].astype(np.int64)]
        log_ppm = self._ppm + [ppm[idx]]
        log_drone = self._drone + [idx]
        # Difference rewards drop each drone's reading of this slot (none if it did not sense).
        groups = newest_groups(np.concatenate(log_drone),
                               np.repeat(np.arange(step + 1), [c.size for c in log_cells]),
                               drones=range(self.n_drones), step=step)
        rewarding = step > 0
        need_full = rewarding and self.config.scheme == 'gt_difference'
        res = self._seq.extend(self._blue, log_cells[-1], log_ppm[-1],
                               groups=groups if need_full else None)
        x_a = res.x_a
        if not rewarding:
            team = float('nan')
            rewards = np.zeros(self.n_drones)
            r_minus = np.full(self.n_drones, np.nan)
        else:
            team = self._team_reward(self.x_a, x_a)
            if self.config.scheme == 'gt_difference':
                cf = res.counterfactuals(groups)
                r_minus = np.array([credit.gt_team_reward(self.truth, c, self.x_b) for c in cf])
            elif self.config.scheme in ('difference', 'difference_bounded'):
                r_minus = credit.team_reward_from_means(
                    float(np.mean(self.x_a)), res.counterfactual_means(groups),
                    bias=self.config.bias)
            else:
                r_minus = np.full(self.n_drones, team)
            rewards = self._split(team, r_minus, sensed)
        self._cells, self._ppm, self._drone = log_cells, log_ppm, log_drone
        self._blue = res
        self.step = step
        self.x_a = x_a
        self.result = SlotResult(step=step, x_a=x_a, variance=res.variance, team_reward=team,
                                 rewards=rewards, r_minus=r_minus, sensed=sensed,
                                 mae_analysis=self._mae(x_a))
        return self.result

    def _split(self, team, r_minus, active):
        scheme = self.config.scheme
        if scheme in ('equal_split', 'gt_equal_split'):
            return credit.equal_split(team, active)
        if scheme in ('difference', 'difference_bounded'):
            return credit.difference_rewards(team, r_minus, gamma=self.config.gamma, active=active,
                                             bounded=scheme == 'difference_bounded')
        return credit.gt_difference_rewards(team, r_minus, active=active)
