"""The offline trainer's configuration: TrainConfig, its presets (quick, paper, cells) and the C51
support each reward scheme needs. The trainer itself is train.py."""
from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from smog_assimilator.assimilation import BIASES, SCHEMES
from smog_assimilator.blue import BlueParams
from smog_common.mission import MissionConfig

from .c51_config import C51Config, support_bounds

#: fields that may change when a run is resumed (the rest must match the checkpoint).
RESUMABLE_FIELDS = ("total_steps", "checkpoint_every", "save_replay", "baselines", "out",
                    "device", "threads", "preset")


# ============================================================================ config
@dataclass(frozen=True)
class TrainConfig:
    """Everything that defines a training run.

    mission: the MissionConfig (n_drones, budgets, alpha, delta, bias, scheme, seed = the
      background's seed, ...).  total_steps: env steps (paper: 1e5).
    c51: overrides of C51Config fields (defaults = Table I / TF-Agents, see c51_config.py);
      v_min and v_max here replace the per-scheme support rule (`support_for`).
    eval_every / eval_episodes / eval_seed: greedy evaluation on env seeds eval_seed ..
      eval_seed + eval_episodes - 1 every eval_every steps (paper: every 1000 steps).
    checkpoint_every: steps between checkpoints (one is also written at the end).
    save_replay: also save the replay buffer (needed for an exact resume; big).
    baselines: also evaluate random / lawnmower / greedy-variance navigation on the eval
      episodes once (baselines.json, lines in the plot).
    out, device ('cpu' | 'cuda'), threads (torch intra-op threads), seed (learner init,
      replay sampling, exploration), preset (a label).
    scenario: the truth field (smog_drone_sim.scenario.scenario_from: '' = the FFT07 surrogate).
    init_checkpoint: start from this BatchedC51 checkpoint (its weights, optimiser and
      counters; an empty replay buffer) instead of fresh weights.
    reward_norm: learn from each episode's rewards divided by mean(sigma(x_b)) of its plume
      (DA schemes), so that returns mean the same on weak and strong plumes; the atoms'
      support is then [-1, 2] ([-2, 2] for bias none). The per-agent returns in the metrics
      are then the normalised ones; the team returns stay in ppm.
    """

    mission: MissionConfig = field(default_factory=MissionConfig)
    total_steps: int = 100_000
    c51: dict[str, Any] = field(default_factory=dict)
    eval_every: int = 1000
    eval_episodes: int = 10
    eval_seed: int = 0
    checkpoint_every: int = 5000
    save_replay: bool = False
    baselines: bool = True
    out: str = "runs/train"
    device: str = "cpu"
    threads: int = 1
    seed: int = 0
    preset: str = "custom"
    scenario: str = ""
    init_checkpoint: str = ""
    reward_norm: bool = False

    def __post_init__(self):
        if isinstance(self.mission, dict):
            object.__setattr__(self, "mission", _mission_from_dict(self.mission))
        object.__setattr__(self, "c51", dict(self.c51))
        errs = []
        for name in ("total_steps", "eval_every", "eval_episodes", "checkpoint_every", "threads"):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v < (0 if name == "total_steps" else 1):
                errs.append(f"{name} must be an integer >= {0 if name == 'total_steps' else 1}, "
                            f"got {v!r}")
        for name in ("seed", "eval_seed"):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v < 0:
                errs.append(f"{name} must be an integer >= 0, got {v!r}")
        if self.device not in ("cpu", "cuda") and not str(self.device).startswith("cuda:"):
            errs.append(f"device must be 'cpu' or 'cuda', got {self.device!r}")
        m = self.mission
        if m.scheme not in SCHEMES:
            errs.append(f"mission.scheme must be one of {SCHEMES}, got {m.scheme!r}")
        if m.bias not in BIASES:
            errs.append(f"mission.bias must be one of {BIASES}, got {m.bias!r}")
        if errs:
            raise ValueError("invalid TrainConfig: " + "; ".join(errs))
        try:
            cfg = C51Config(**self.c51)
        except TypeError as e:
            raise ValueError(f"invalid TrainConfig.c51 overrides: {e}") from None
        if cfg.buffer_capacity < cfg.learning_starts:
            raise ValueError(f"buffer_capacity ({cfg.buffer_capacity}) must be >= learning_starts "
                             f"({cfg.learning_starts}), or learning never starts")

    def replace(self, **changes) -> TrainConfig:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["mission"] = dataclasses.asdict(self.mission)
        return json.loads(json.dumps(d))  # plain JSON types (tuples -> lists)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"unknown TrainConfig fields {sorted(unknown)}")
        return cls(**d)


def _mission_from_dict(d: dict[str, Any]) -> MissionConfig:
    d = dict(d)
    if isinstance(d.get("budgets"), list):
        d["budgets"] = tuple(d["budgets"])
    names = {f.name for f in dataclasses.fields(MissionConfig)}
    unknown = set(d) - names
    if unknown:
        raise ValueError(f"unknown MissionConfig fields {sorted(unknown)}")
    return MissionConfig(**d)


def _quick() -> TrainConfig:
    """CI smoke run (a few seconds): 3 drones with short 500 m budgets, small batches."""
    return TrainConfig(
        mission=MissionConfig(budgets=500.0), total_steps=300,
        c51=dict(batch_size=32, buffer_capacity=5000, learning_starts=100, lr=1e-4),
        eval_every=100, eval_episodes=2, checkpoint_every=100, baselines=True,
        out="runs/quick", preset="quick")


def _paper() -> TrainConfig:
    """Paper Table I / V.A: default mission (3 drones, 2000 m, alpha 0.3, difference rewards),
    C51 defaults (lr 1e-5, batch 128, buffer 3e5, gamma 0.99, target update 3, epsilon 0.1),
    1e5 steps, evaluation every 1000 steps on 10 fixed episodes (seeds 0..9).  Two torch
    threads: on an idle 2-core machine about 92 steps/s against 66 with one (1e5 steps in
    about 18 min instead of 25), but beside other busy processes one thread is faster (a
    C51 update measured at 25 per s on two threads against 70 on one)."""
    return TrainConfig(mission=MissionConfig(), total_steps=100_000, c51={}, eval_every=1000,
                       eval_episodes=10, checkpoint_every=5000, out="runs/paper", preset="paper",
                       threads=2)


#: The improved learner (DA-IQL-Cells): one network shared by the actions over each
#: action's features (features.py) instead of the paper's map input; Adam at 2.5e-4 with
#: epsilon decaying 1 -> 0.05 over the first 1e4 steps (the paper: 1e-5, constant 0.1), a
#: target refreshed every 250 updates (the paper: 3), batch 64 and a 2e4 buffer (an
#: observation is 101 x 13 values).  experiments/run.py measures each choice (`ablations`).
CELLS_C51 = dict(cell_features=13, hidden=(64, 64), lr=2.5e-4, batch_size=64,
                 buffer_capacity=20_000, learning_starts=1000, epsilon_start=1.0,
                 epsilon_end=0.05, epsilon_decay_steps=10_000, target_update_period=250)


def _cells() -> TrainConfig:
    """The improved learner on the default mission's fleet (3 drones, 2000 m, alpha 0.3),
    trained on the training plumes of the family (a plume per episode) with the bounded
    difference rewards normalised per plume, evaluated on held-out plumes: 3e4 steps."""
    return TrainConfig(mission=MissionConfig(scheme="difference_bounded"), total_steps=30_000,
                       c51=dict(CELLS_C51), eval_every=1000, eval_episodes=10,
                       checkpoint_every=5000, out="runs/cells", preset="cells",
                       scenario="plume:train", reward_norm=True)


def _cells_quick() -> TrainConfig:
    """The improved learner in a CI-sized run (a few seconds in-process): 3 drones with
    500 m, one plume (FFT07), learning from step 100, epsilon 1 -> 0.05 over 300 steps."""
    return TrainConfig(mission=MissionConfig(budgets=500.0, scheme="difference_bounded"),
                       total_steps=300, c51=dict(CELLS_C51, buffer_capacity=5000,
                                                 learning_starts=100, epsilon_decay_steps=300,
                                                 target_update_period=50),
                       eval_every=100, eval_episodes=2, checkpoint_every=100, baselines=False,
                       out="runs/cells_quick", preset="cells_quick", reward_norm=True)


TRAIN_PRESETS: dict[str, Callable[[], TrainConfig]] = {"quick": _quick, "paper": _paper,
                                                       "cells": _cells, "cells_quick": _cells_quick}


def preset(name: str, **changes) -> TrainConfig:
    """A labelled preset ('quick' | 'paper' | 'cells' | 'cells_quick'), with TrainConfig
    fields replaced by `changes`."""
    if name not in TRAIN_PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(TRAIN_PRESETS)}")
    return TRAIN_PRESETS[name]().replace(**changes)


# ============================================================================ support
def mean_sigma_b(mission: MissionConfig, x_b) -> float:
    """mean(sigma_b), the mean prior error std BLUE assumes of x_b: the DA rewards' scale.
    The one rule for their C51 support and for reward_norm's division, of the offline trainer
    and of the policy node's learner alike."""
    blue = BlueParams(alpha=mission.alpha, delta=mission.delta)
    return float(blue.sigma(np.asarray(x_b)).mean())


def support_for(mission: MissionConfig, x_b, resolution: float, gamma: float
                ) -> tuple[float, float, str]:
    """(v_min, v_max, rule) of the C51 atoms for this mission's reward scheme (module doc)."""
    if mission.scheme.startswith("gt_"):
        horizon = int(math.floor(float(np.max(mission.budget_array())) / resolution)) + 1
        lo, hi = support_bounds(0.0, 1.0, gamma, horizon=horizon, margin=0.05)
        return lo, hi, f"GT: support_bounds(0, 1, gamma={gamma}, horizon={horizon}, margin=0.05)"
    s = mean_sigma_b(mission, x_b)
    lo = -2.0 * s if mission.bias == "none" else -s
    return lo, 2.0 * s, f"DA: [{lo / s:g}, 2] x mean(sigma_b) = {s:.4g} ppm"


def _normalised_support(mission: MissionConfig) -> tuple[float, float, str]:
    lo = -2.0 if mission.bias == "none" else -1.0
    return lo, 2.0, f"DA, rewards / mean(sigma_b) of each episode: [{lo:g}, 2]"


def c51_config(cfg: TrainConfig, x_b, resolution: float) -> tuple[C51Config, str]:
    """The learners' C51Config: the preset's overrides, with the support of `support_for`
    unless v_min / v_max are given; and the rule that set the support."""
    base = C51Config(**cfg.c51)
    if "v_min" in cfg.c51 or "v_max" in cfg.c51:
        return base, "given"
    if cfg.reward_norm and not cfg.mission.scheme.startswith("gt_"):
        lo, hi, rule = _normalised_support(cfg.mission)
    else:
        lo, hi, rule = support_for(cfg.mission, x_b, resolution, base.gamma)
    return base.replace(v_min=lo, v_max=hi), rule
