"""Policy distillation of the rollout planner into a cell-feature C51 (torch, no rclpy).

The rollout planner (planners/rollout.py, RolloutVariance) beats greedy per metre on tight
budgets but simulates the rest of the mission for each of every drone's candidates; the
cell-feature network (features.py) scores a cell in one small forward pass. Here the network
learns to choose as the rollout does (Rusu et al. 2016, "Policy Distillation"), so that the
result is an ordinary cell-feature checkpoint: `BatchedC51.save` / `load`, flown by
policies.LearnedPolicy, a start for DA-reward training (TrainConfig.init_checkpoint).

    net, summary = distil(mission, 'plume:train', DistillConfig(), seed=0)

* Samples: one per (slot, drone that moves). Drones choose in turn, as act_in_turn and
  RolloutVariance.in_turn do: drone j's features (CellFeatures(view, picks[:j])) and its
  teacher values both see the picks of drones 0..j-1 of the policy that flies the slot.
* Teacher target: over the rollout's candidates c, with V_c the total posterior variance
  its future leaves, softmax(-(V_c - min V) / (tau * (max V - min V))) ('soft'), or one-hot
  on argmin V ('onehot'); zero on every other action.
* Student: softmax(Q / T) over the legal actions, Q = the C51's expected value per action;
  loss: the cross-entropy to the target (Rusu et al.'s KL with the teacher's entropy left
  out). One policy for every drone: the decision is the same kind for each (its features
  are its own), so a 1-row network learns from all drones' samples and is copied into the N
  rows of the team's BatchedC51.
* DAgger (Ross et al. 2011): iteration 0 flies the teacher; iterations 1..dagger fly the
  student (greedy; each slot the teacher's instead with probability beta) and the teacher
  labels the states the student reaches. The data are aggregated; the network trains on
  all of them after every iteration, from where it stood.
* Episodes: reset seeds SEED0 + 10^4 seed + e (never an evaluation block's, experiments'
  EVAL_SEED0 = 10^4 + 100 seed + j, j < 100), plumes of `scenario` (for 'plume:train' the
  family's training plumes only, family.episode_plumes). Every val_every-th episode is held
  out: agreement with the teacher there is what the progress lines report.

Measured (experiments `planners` and `distill`, quick preset: 600 episodes, 10 iterations,
paired over 120 episodes): ahead of greedy per metre on every setting; +0.002 to +0.013
behind the rollout where budgets are tight (0 inside the CI on four of six), ahead of it on
the default mission; DAgger 0.009-0.015 ahead of cloning the teacher's states alone with as
many episodes, soft targets 0.002-0.011 ahead of one-hot. Agreement with the teacher falls
with the iterations (0.70 on its own states, 0.50 on the student's): the states the student
reaches are the harder ones. A DA fine-tune from the checkpoint (6000 steps of train.py,
epsilon 0.05) lost 0.04: the distilled Q are logits of the teacher's choice, not returns.
"""
from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from smog_common.mission import MissionConfig
from smog_drone_sim.family import episode_plumes
from smog_drone_sim.scenario import scenario_from

from ..env import SmogParallelEnv
from ..planners.features import N_FEATURES, CellFeatures, act_in_turn
from ..planners.rollout import RolloutVariance
from ..planners.team_view import view_from_env
from .c51 import BatchedC51
from .train_config import CELLS_C51, TrainConfig, c51_config

SEED0 = 1_000_000
TARGETS = ('soft', 'onehot')


@dataclass(frozen=True)
class DistillConfig:
    """episodes: flown per iteration (iteration 0: the teacher; 1..dagger: the student);
    beta: chance a student iteration's slot is flown by the teacher; target / tau: the
    teacher's distribution (module doc); temperature: T of the student's softmax(Q / T) (Q
    lies in the C51 support, the normalised DA rewards' [-1, 2]); epochs: over the aggregate
    after each iteration; val_every: every val_every-th episode held out; horizon /
    candidates: the teacher's."""

    episodes: int = 60
    dagger: int = 9
    beta: float = 0.0
    target: str = 'soft'
    tau: float = 0.1
    temperature: float = 0.05
    epochs: int = 6
    batch_size: int = 128
    lr: float = 1e-3
    val_every: int = 5
    horizon: int = 10
    candidates: int = 16

    def __post_init__(self):
        if self.target not in TARGETS:
            raise ValueError(f'target must be one of {TARGETS}, got {self.target!r}')
        if self.episodes * (self.dagger + 1) > 10_000:  # a seed's block of reset seeds
            raise ValueError('at most 10^4 episodes in all (episodes * (dagger + 1))')
        if self.val_every < 2:
            raise ValueError(f'val_every must be >= 2, got {self.val_every!r}')
        if not 0.0 <= self.beta <= 1.0:
            raise ValueError(f'beta must be in [0, 1], got {self.beta!r}')


class Samples:
    """The aggregated data: per sample the drone's features (A * F), legal mask (A), teacher
    target (A), the teacher's choice, and whether it is held out."""

    def __init__(self):
        self.obs, self.mask, self.target, self.choice, self.val = [], [], [], [], []

    def add(self, obs, mask, target, choice, val) -> None:
        self.obs.append(obs)
        self.mask.append(mask)
        self.target.append(target)
        self.choice.append(choice)
        self.val.append(val)

    def arrays(self, val: bool):
        keep = np.array(self.val) == val
        obs, mask, target = (torch.as_tensor(np.array(v)[keep])
                             for v in (self.obs, self.mask, self.target))
        return obs, mask, target, np.array(self.choice)[keep]

    def __len__(self) -> int:
        return len(self.obs)


def teacher_target(cand, values, n_actions: int, cfg: DistillConfig) -> np.ndarray:
    """(A,) the teacher's distribution over actions (module doc)."""
    t = np.zeros(n_actions, np.float32)
    spread = float(values.max() - values.min())
    if cfg.target == 'onehot' or spread <= 0.0:
        t[cand[np.argmin(values)]] = 1.0
        return t
    w = np.exp(-(values - values.min()) / (cfg.tau * spread))
    t[cand] = w / w.sum()
    return t


def student_q(net: BatchedC51, obs: torch.Tensor) -> torch.Tensor:
    """(B, A) expected Q of row 0 of `net`, with graph."""
    return net._expected(torch.softmax(net._logits(net.params, obs[None]), dim=-1))[0]


def agreement(net: BatchedC51, obs, mask, choice) -> float:
    """Share of samples whose greedy legal action is the teacher's choice."""
    if len(choice) == 0:
        return float('nan')
    with torch.no_grad():
        q = student_q(net, obs).masked_fill(~mask, float('-inf'))
    return float((q.argmax(-1).numpy() == choice).mean())


def _fit(one: BatchedC51, opt, data: Samples, cfg: DistillConfig, rng, log, tag: str) -> None:
    obs, mask, target, choice = data.arrays(val=False)
    vobs, vmask, _, vchoice = data.arrays(val=True)
    for epoch in range(cfg.epochs):
        order, total = rng.permutation(len(choice)), 0.0
        for k in range(0, len(order), cfg.batch_size):
            b = torch.as_tensor(order[k:k + cfg.batch_size])
            logits = (student_q(one, obs[b]) / cfg.temperature).masked_fill(~mask[b],
                                                                             float('-inf'))
            logp = F.log_softmax(logits, dim=-1).nan_to_num(neginf=0.0)  # illegal: target 0
            loss = -(target[b] * logp).sum(-1).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total += loss.item() * len(b)
        loss = total / max(len(order), 1)
        log(f'[distill] {tag} epoch {epoch + 1}/{cfg.epochs}: loss {loss:.4f}, '
            f'agreement train {agreement(one, obs, mask, choice):.3f} '
            f'held-out {agreement(one, vobs, vmask, vchoice):.3f} ({len(choice)} + {len(vchoice)} '
            f'samples)')


def _tile(one: BatchedC51, net: BatchedC51) -> None:
    """Row 0 of `one` into every row of `net` (online and target networks)."""
    with torch.no_grad():
        for p, q in zip(net.params, one.params):
            p.copy_(q[:1].expand_as(p))
    net.update_target(tau=1.0)


def _fly(env, net, teacher: RolloutVariance, feats: CellFeatures, data: Samples, cfg, reset_seed,
         scenario, student: bool, val: bool, rng) -> None:
    """One episode: each slot flown by the teacher, or by the student (greedy) unless the
    beta draw gives it to the teacher; every moving drone's state labelled by the teacher."""
    env.reset(seed=reset_seed, options={'scenario': scenario})
    n_actions = env.n_actions
    rngs = [np.random.default_rng(0) for _ in range(net.n_agents)]  # greedy: never drawn
    while env.agents:
        view = view_from_env(env, reset_seed)
        if student and rng.random() >= cfg.beta:
            acts, seen = act_in_turn(net, lambda picks, v=view: feats(v, picks, (len(picks),)),
                                     view.action_mask, 0.0, rngs, view.active)
            _, scored = teacher.in_turn(view, picks=acts)
        else:
            acts, scored = teacher.in_turn(view)
            seen = {i: feats(view, acts[:i], (i,))[i] for i, _, _ in scored}
        for i, cand, values in scored:
            data.add(seen[i], view.action_mask[i].astype(bool), teacher_target(
                cand, values, n_actions, cfg), int(cand[np.argmin(values)]), val)
        env.step({a: int(acts[i]) for i, a in enumerate(env.possible_agents) if a in env.agents})


def distil(mission: MissionConfig, scenario: str, cfg: DistillConfig, seed: int,
           log: Callable[[str], None] = print) -> tuple[BatchedC51, dict]:
    """The team's cell-feature BatchedC51 distilled from RolloutVariance on `mission` (its
    metadata's mission: BLUE's parameters for features.features_for), and a summary
    (samples, agreements, wall time). scenario: a TrainConfig.scenario ('' = FFT07,
    'plume:train' = a training plume of the family per episode)."""
    t0 = time.perf_counter()
    grid, N = mission.grid, mission.n_drones
    plumes = episode_plumes(scenario, mission.seed, grid)
    if plumes is None:
        fixed = scenario_from(scenario, grid)
        plumes = lambda k: fixed  # noqa: E731
    c51, rule = c51_config(TrainConfig(mission=mission, c51=dict(CELLS_C51), reward_norm=True),
                           None, grid.resolution)
    n_actions = grid.n + 1
    net = BatchedC51(N, n_actions * N_FEATURES, n_actions, c51, seed=seed)
    net.metadata = {'trainer': 'smog_planner.learning.distill',
                    'mission': dataclasses.asdict(mission), 'support_rule': rule,
                    'distill': dataclasses.asdict(cfg)}
    one = BatchedC51(1, net.obs_dim, n_actions, c51, seed=seed)  # starts as the team's row 0
    opt = torch.optim.Adam(one.params, lr=cfg.lr)  # the checkpoint keeps a fresh RL optimiser
    env = SmogParallelEnv(mission)
    teacher = RolloutVariance(mission.alpha, mission.delta, mission.v0, horizon=cfg.horizon,
                              candidates=cfg.candidates)
    feats = CellFeatures(mission.alpha, mission.delta, mission.v0)
    data, rng = Samples(), np.random.default_rng([seed, 0xD157])
    for it in range(cfg.dagger + 1):
        for e in range(cfg.episodes):
            k = it * cfg.episodes + e
            _fly(env, net, teacher, feats, data, cfg, SEED0 + 10_000 * seed + k,
                 plumes(10_000 * seed + k), it > 0, k % cfg.val_every == cfg.val_every - 1, rng)
        log(f'[distill] iteration {it} ({"student" if it else "teacher"} flying): '
            f'{cfg.episodes} episodes, {len(data)} samples, {time.perf_counter() - t0:.0f} s')
        _fit(one, opt, data, cfg, rng, log, f'iteration {it}')
        _tile(one, net)
    obs, mask, _, choice = data.arrays(val=False)
    vobs, vmask, _, vchoice = data.arrays(val=True)
    return net, {'samples': len(data), 'agreement_train': agreement(one, obs, mask, choice),
                 'agreement_heldout': agreement(one, vobs, vmask, vchoice),
                 'wall_s': time.perf_counter() - t0}
