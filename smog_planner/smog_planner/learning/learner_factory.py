"""The learner of one drone's online training (policy mode train), without ROS: the offline
trainer's preset for the mission, a cell-feature learner's features, where it starts (its
own newest good checkpoint generation, else `init_checkpoint`'s row for the drone, else
fresh weights from the drone's streams), its TensorBoard scalars and what its rewards are
divided by.

Two steps, plan then build, so that the node subscribes what the learner needs (a
cell-feature learner's teammates' waypoints) before the checkpoints are read.
"""
from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Optional

import torch
from torch.utils.tensorboard import SummaryWriter

from smog_common.grid import Grid

from ..observation import obs_dim
from ..params import PolicyParams
from ..planners.features import N_FEATURES, CellFeatures
from .c51_config import C51Config
from .learner import Learner
from .online import OnlineLearner, resume
from .train_config import TrainConfig, c51_config, mean_sigma_b, preset


@dataclass(frozen=True)
class LearnerPlan:
    """What one drone of the mission learns with: the preset (cfg), its C51 config and the
    rule that set the atoms' support, a cell-feature learner's features (None: the team
    observation) and the network's sizes."""

    params: PolicyParams
    cfg: TrainConfig
    c51: C51Config
    rule: str
    features: Optional[CellFeatures]
    obs_dim: int
    n_actions: int

    @classmethod
    def of(cls, p: PolicyParams, x_b, grid: Grid, n_drones: int) -> LearnerPlan:
        """The plan for a fleet of n_drones on grid, the atoms' support from x_b."""
        torch.set_num_threads(p.threads)
        cfg = preset(p.preset, mission=p.mission(n_drones), seed=p.seed)
        c51, rule = c51_config(cfg, x_b, grid.resolution)
        d, a = obs_dim(grid.n, n_drones), grid.n + 1
        features = None
        if c51.cell_features:
            m = cfg.mission
            features, d = CellFeatures(m.alpha, m.delta, m.v0), a * N_FEATURES
        return cls(p, cfg, c51, rule, features, d, a)

    def build(self, drone_id: str, agent: int, info: Callable[[str], None],
              warn: Callable[[str], None]) -> DroneLearner:
        """Drone `drone_id`'s learner, row `agent` of the fleet, resumed from
        <run_dir>/<drone_id> where a good generation is (the others set aside, each reported
        to warn). With run_dir it writes params.json there and TensorBoard scalars to
        <run_dir>/tb/<drone_id>. CheckpointError where a checkpoint is another mission's:
        the drone cannot train."""
        p, d, a = self.params, self.obs_dim, self.n_actions
        folder = os.path.join(p.run_dir, drone_id) if p.run_dir else None
        found = resume(folder, dict(obs_dim=d, n_actions=a, agents=[agent]), warn,
                       set_aside=True) if folder else None
        if found is not None:
            learner, _, gen = found
            info(f'{drone_id}: resuming online training from {gen} (step {learner.steps})')
        elif p.init_checkpoint:
            learner = Learner.from_checkpoint(p.init_checkpoint, p.seed, [agent], d, a,
                                              p.device)
            info(f'{drone_id}: online training from {p.init_checkpoint} (row {agent}, '
                 f'step {learner.steps})')
        else:
            learner = Learner.create(d, a, self.c51, p.seed, [agent], device=p.device)
            info(f'{drone_id}: online training from scratch, preset {p.preset}, support '
                 f'[{self.c51.v_min:.4g}, {self.c51.v_max:.4g}] ({self.rule})')
        # What flying it needs to know (a cell-feature learner's features: features_for).
        learner.net.metadata = {'trainer': 'policy mode train',
                                'mission': dataclasses.asdict(self.cfg.mission)}
        writer = scalars = None
        if folder:
            os.makedirs(folder, exist_ok=True)
            with open(os.path.join(folder, 'params.json'), 'w') as f:
                json.dump(dataclasses.asdict(p), f, indent=1)
            writer = SummaryWriter(os.path.join(p.run_dir, 'tb', drone_id), flush_secs=10)
            scalars = writer.add_scalar
        else:
            warn(f'{drone_id}: no run_dir: online training keeps no checkpoint')
        online = OnlineLearner(learner, a - 1, folder, p.checkpoint_every, log=info,
                               scalars=scalars)  # a - 1: landing, the last action
        if found is not None:
            online.checkpoint, online.last_return = found[2], found[1]['last_return']
        return DroneLearner(self, online, writer)


@dataclass
class DroneLearner:
    """A drone's online learner with its plan and TensorBoard writer (None without run_dir)."""

    plan: LearnerPlan
    online: OnlineLearner
    writer: Optional[SummaryWriter]
    # (x_b, its reward scale) of a learner with reward_norm
    _scale: tuple = field(default=(None, 1.0), init=False, repr=False)

    @property
    def features(self) -> Optional[CellFeatures]:
        return self.plan.features

    def reward_scale(self, x_b) -> float:
        """What the learner's rewards are divided by: with the preset's reward_norm, the mean
        prior standard deviation of the current x_b, as the offline trainer's."""
        cfg = self.plan.cfg
        if not cfg.reward_norm:
            return 1.0
        if self._scale[0] is not x_b:
            self._scale = (x_b, mean_sigma_b(cfg.mission, x_b))
        return self._scale[1]

    def close(self) -> None:
        """Keep what it has learnt and flush its scalars (the node's teardown)."""
        self.online.save()
        if self.writer is not None:
            self.writer.close()
