"""Which episode the mission flies next: plain or training episodes until `episodes` or
`steps`, and, for online training, blocks of evaluation episodes every `eval_every` steps.

The evaluation protocol is the offline trainer's (smog_planner.learning.train): the greedy policy on
episodes that start where SmogParallelEnv.reset(seed=s) starts them, for the held-out seeds
s = eval_seed .. eval_seed + eval_episodes - 1, the same at every evaluation, never learned
from. A block runs before the first training episode (the untrained learners), after the
training episode in which the step count passes a multiple of eval_every, and at the end.
Over ROS an evaluation waits for the end of a training episode, so its row carries the step
count it was really taken at (the offline trainer evaluates mid-episode, at the multiple).

Steps are training slots (transitions each learner stores: one per global state after the
start); evaluation slots do not count.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from smog_common.mission import random_start_cells


@dataclass(frozen=True)
class ScheduleConfig:
    """steps: stop once this many training steps are done; else (steps 0) episodes: stop
    after this many episodes (both 0: run until stopped). eval_every: steps between
    evaluations (0: none, every episode a plain one)."""

    episodes: int = 0
    steps: int = 0
    eval_every: int = 0
    eval_episodes: int = 10
    eval_seed: int = 0

    def __post_init__(self):
        for name in ('episodes', 'steps', 'eval_every', 'eval_seed'):
            if getattr(self, name) < 0:
                raise ValueError(f'{name} must be >= 0, got {getattr(self, name)}')
        if self.eval_every and self.eval_episodes < 1:
            raise ValueError(f'eval_episodes must be >= 1 with eval_every, got '
                             f'{self.eval_episodes}')


@dataclass(frozen=True)
class NextEpisode:
    evaluation: bool
    start_cells: Optional[np.ndarray]  # None: the coordinator's random stream


@dataclass(frozen=True)
class EvalRow:
    """One point of the learning curve: the evaluation block taken after `step` steps."""

    step: int
    episodes: int                      # training episodes finished
    mae: tuple                         # final MAE(x_a) of each evaluation episode (ppm)
    mae_background: float = float('nan')  # MAE(x_b) of the plume evaluated on

    @property
    def mean(self) -> float:
        return float(np.mean(self.mae))

    @property
    def std(self) -> float:  # population std, as the offline trainer's metrics
        return float(np.std(self.mae))


class Schedule:
    def __init__(self, config: ScheduleConfig, n_cells: int, n_drones: int):
        self.config = config
        self.eval_starts = [random_start_cells(np.random.default_rng(config.eval_seed + k),
                                               n_cells, n_drones)
                            for k in range(config.eval_episodes if config.eval_every else 0)]
        self.steps = 0                 # training steps done
        self.episodes = 0              # training episodes finished
        self.rows: list[EvalRow] = []
        self._block: list[float] = []  # MAEs of the evaluation block in flight
        self._in_eval = bool(self.eval_starts)  # the untrained policy is evaluated first
        self._evaluated_at = -1        # step of the latest finished evaluation

    @property
    def training(self) -> bool:
        """Whether the episodes are learned from (evaluation is on)."""
        return bool(self.eval_starts)

    def _limit_reached(self) -> bool:
        c = self.config
        if c.steps:
            return self.steps >= c.steps
        return bool(c.episodes and self.episodes >= c.episodes)

    def next(self) -> Optional[NextEpisode]:
        """The episode to fly next, or None when the mission is over."""
        if self._in_eval:
            return NextEpisode(True, self.eval_starts[len(self._block)].copy())
        if self._limit_reached():
            return None
        return NextEpisode(False, None)

    def finished(self, steps: int, mae: float, mae_background: float = float('nan')
                 ) -> Optional[EvalRow]:
        """Account for the episode just flown (its slots, final MAE(x_a) and the plume's
        MAE(x_b)); returns the curve row when it closed an evaluation block."""
        if self._in_eval:
            self._block.append(float(mae))
            if len(self._block) < len(self.eval_starts):
                return None
            row = EvalRow(self.steps, self.episodes, tuple(self._block), float(mae_background))
            self.rows.append(row)
            self._block, self._in_eval, self._evaluated_at = [], False, self.steps
            return row
        before, self.steps, self.episodes = self.steps, self.steps + int(steps), \
            self.episodes + 1
        if self.training:
            every = self.config.eval_every
            crossed = math.floor(self.steps / every) > math.floor(before / every)
            self._in_eval = crossed or (self._limit_reached() and
                                        self._evaluated_at != self.steps)
        return None
