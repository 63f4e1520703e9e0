"""Offline trainer of the independent C51 learners (paper III.C, V.A, Table I), in one file.

    python -m smog_planner.train --preset quick --out runs/quick          # seconds, for CI
    python -m smog_planner.train --preset paper --out runs/paper          # Table I, 1e5 steps
    python -m smog_planner.train --preset paper --out runs/paper --resume --steps 200000
    python -m smog_planner.train --preset paper --out runs/a07 --alpha 0.7 --scheme equal_split

Read top to bottom like a CleanRL script: config and presets, support bounds, the
checkpoint set, evaluation, the training loop (`train`), plots, CLI.  Outputs in --out:

    metrics.csv         one row per evaluation (columns: METRIC_COLUMNS)
    curves.png          eval MAE(x_a) vs step (mean +- std band), MAE(x_b) line, baselines
    baselines.json      random / lawnmower / greedy-variance MAE on the same eval episodes
    checkpoint.pt       the learners (BatchedC51.save; load with make_policy('greedy', ...))
    trainer_state.json  step, episode, RNG states, the episode in flight, metric accumulators
    replay.npz          the replay buffer (only with save_replay: ~3 kB per step, 3 drones)

One training step = one joint env step of the team: every drone acts (epsilon-greedy over
its legal actions), the env flies the slot, the joint transition goes into the replay
buffer, and all N learners take one C51 update every `train_every` steps once the buffer
holds `learning_starts` transitions.  total_steps counts env steps (= updates for
train_every 1, as in TF-Agents' C51 tutorial with one collect step per iteration).

Choices the paper leaves open (on top of those documented in c51.py)
--------------------------------------------------------------------
* Episodes: `env.reset(seed=s)` with s drawn from the trainer's episode generator, so each
  episode starts from new random distinct cells (paper III.C).  The background x_b is the
  mission's (one simulated map per mission, as the paper).
* Warm-up: the first `learning_starts` steps act uniformly at random over the legal actions
  (epsilon = 1; TF-Agents' tutorial collects them with a random policy, CleanRL's epsilon
  starts at 1); then epsilon = C51Config.epsilon(step) (TF-Agents default: constant 0.1).
* Landed drones.  The env drops an agent once it lands, but the learners and the buffer are
  batched over all N drones and sample the same joint transitions for every agent.  A landed
  drone's row is stored as an *absorbing* transition:
      obs = next_obs = its last observation (the one returned when it landed),
      action = land, reward = 0, next mask = land only, done = True.
  Its C51 target is then exactly the point mass at 0, which IS the value of a landed drone
  (every scheme gives it 0 from then on), so these rows add no bias; they only repeat a
  state the drone really reached.  The landing transition itself (a live drone choosing land)
  is stored with the env's reward and done = True (terminated: no bootstrap); a move is
  stored with done = False and bootstraps from the next state's legal actions.  The
  alternative, a per-row validity mask, would need the buffer and the loss to carry one;
  the absorbing row gives the same fixed point without that.
* Evaluation: the greedy policy (epsilon 0) through policies.run_episode(LearnedPolicy) on
  the fixed env seeds eval_seed, eval_seed + 1, ... (the same start cells at every
  evaluation, and the seeds 0..9 the baselines were measured on by default).  Reported:
  mean and population std (ddof 0) of the final MAE(x_a) over those episodes, and MAE(x_b).
  An evaluation runs at step 0 (untrained), every eval_every steps and at the end.
* Support [v_min, v_max] of the atoms, per scheme (`support_for`):
    DA rewards (equal_split, difference; ppm): the team return telescopes, sum_t R_t =
    mean(x_a_0) - mean(x_a_T): at most about the background's mean over-estimate, whatever
    the horizon, so per-step worst cases (support_bounds) would be ~40x too wide.  We scale
    with what BLUE assumes the background error is, s = mean(sigma_b) = mean(alpha |x_b|)
    (no truth needed), and take [-s, 2s] ([-2s, 2s] for bias 'none', whose reward has no
    sign).  On the default surrogate s = 5.3 ppm at alpha 0.3 (TF-Agents' +-10 at the paper's
    alpha); the per-agent discounted returns measured under random, lawnmower and
    greedy-variance navigation (N = 1..3, alpha 0.1..0.7, difference and equal split) lie in
    [-0.55 s, 1.1 s].
    GT rewards (gt_*; dimensionless, eq. 8): each slot's team reward is <= 1 and >= 0 once
    the analysis beats the background, and a drone flies at most T = floor(B_max /
    resolution) + 1 slots, so support_bounds(0, 1, gamma, horizon=T, margin=0.05).
  v_min / v_max given in the C51 overrides replace the rule.
* Checkpoints (every checkpoint_every steps and at the end) are a *set*: replay.npz (if
  save_replay), checkpoint.pt, then trainer_state.json, each written to a temporary file and
  renamed.  The state names the step; on resume the learner's env_step and the buffer's
  total_added must agree with it, otherwise CheckpointError (a crash between the writes).
  A checkpoint may fall mid-episode: the state keeps the episode's env seed and the joint
  actions so far, and resume replays them (the env is deterministic given both), checked
  against a fingerprint of the observations.  With the buffer saved, a resumed run is
  bit-identical to an uninterrupted one on CPU; without it, resume starts from an empty
  buffer (learning pauses until it holds learning_starts transitions again) and says so.
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import hashlib
import json
import math
import os
import signal
import sys
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch

from smog_assimilator.assimilation import SCHEMES, BIASES
from smog_assimilator.blue import BlueParams
from smog_common.mission import MissionConfig

from .c51 import BatchedC51, C51Config, CheckpointError, support_bounds
from .env import SmogParallelEnv
from .observation import obs_dim
from .policies import GreedyVariance, Lawnmower, LearnedPolicy, RandomNavigation, run_episode
from .replay import MultiAgentReplayBuffer

__all__ = ["TrainConfig", "PRESETS", "preset", "train", "support_for", "plot_curves",
           "read_metrics", "METRIC_COLUMNS", "CheckpointError", "main"]

STATE_FORMAT = "smog_planner.train.TrainerState"
STATE_VERSION = 1
CHECKPOINT_NAME, STATE_NAME, REPLAY_NAME = "checkpoint.pt", "trainer_state.json", "replay.npz"
METRICS_NAME, PLOT_NAME, BASELINES_NAME = "metrics.csv", "curves.png", "baselines.json"

METRIC_COLUMNS = (
    "step",               # env steps done
    "episodes",           # training episodes finished
    "train_steps",        # C51 updates done
    "epsilon",            # exploration rate of the last step
    "mean_return",        # per-agent undiscounted return, mean over agents and over the
                          # training episodes finished since the previous row (NaN: none)
    "team_return",        # sum_t R_t of those episodes (mean)
    "train_mae",          # final MAE(x_a) of those (exploring) training episodes (mean)
    "loss",               # C51 cross-entropy, mean over agents and updates since the last row
    "q_taken",            # mean expected Q of the taken actions in those updates
    "eval_mae_mean",      # greedy policy, final MAE(x_a) over the eval episodes (ppm)
    "eval_mae_std",       # population std of the same
    "eval_mae_background",  # MAE(x_b) (ppm), the same for every episode of a mission
    "eval_team_return",   # mean team return of the eval episodes
    "eval_steps",         # mean slots per eval episode
    "eval_illegal",       # illegal actions in the eval episodes (must stay 0)
    "wall_time_s",        # training wall time so far, over all resumes
)

#: fields that may change when a run is resumed (the rest must match the checkpoint).
RESUMABLE_FIELDS = ("total_steps", "checkpoint_every", "save_replay", "baselines", "out",
                    "device", "threads", "preset")


# ============================================================================ config
@dataclass(frozen=True)
class TrainConfig:
    """Everything that defines a training run.

    mission: the MissionConfig (n_drones, budgets, alpha, delta, bias, scheme, seed = the
      background's seed, ...).  total_steps: env steps (paper: 1e5).
    c51: overrides of C51Config fields (defaults = Table I / TF-Agents, see c51.py); v_min
      and v_max here replace the per-scheme support rule (`support_for`).
    eval_every / eval_episodes / eval_seed: greedy evaluation on env seeds eval_seed ..
      eval_seed + eval_episodes - 1 every eval_every steps (paper: every 1000 steps).
    checkpoint_every: steps between checkpoints (one is also written at the end).
    save_replay: also save the replay buffer (needed for an exact resume; big).
    baselines: also evaluate random / lawnmower / greedy-variance navigation on the eval
      episodes once (baselines.json, lines in the plot).
    out, device ('cpu' | 'cuda'), threads (torch intra-op threads), seed (learner init,
      replay sampling, episode start cells, exploration), preset (a label).
    """

    mission: MissionConfig = field(default_factory=MissionConfig)
    total_steps: int = 100_000
    c51: Dict[str, Any] = field(default_factory=dict)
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

    def replace(self, **changes) -> "TrainConfig":
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> Dict[str, Any]:
        d = dataclasses.asdict(self)
        d["mission"] = dataclasses.asdict(self.mission)
        return json.loads(json.dumps(d))  # plain JSON types (tuples -> lists)

    @classmethod
    def from_dict(cls, d: Dict[str, Any]) -> "TrainConfig":
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"unknown TrainConfig fields {sorted(unknown)}")
        return cls(**d)


def _mission_from_dict(d: Dict[str, Any]) -> MissionConfig:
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
    1e5 steps, evaluation every 1000 steps on 10 fixed episodes (seeds 0..9)."""
    return TrainConfig(mission=MissionConfig(), total_steps=100_000, c51={}, eval_every=1000,
                       eval_episodes=10, checkpoint_every=5000, out="runs/paper", preset="paper")


PRESETS: Dict[str, Callable[[], TrainConfig]] = {"quick": _quick, "paper": _paper}


def preset(name: str, **changes) -> TrainConfig:
    """A labelled preset ('quick' | 'paper'), with TrainConfig fields replaced by `changes`."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}")
    return PRESETS[name]().replace(**changes)


# ============================================================================ support
def support_for(mission: MissionConfig, x_b, resolution: float, gamma: float
                ) -> Tuple[float, float, str]:
    """(v_min, v_max, rule) of the C51 atoms for this mission's reward scheme (module doc)."""
    if mission.scheme.startswith("gt_"):
        horizon = int(math.floor(float(np.max(mission.budget_array())) / resolution)) + 1
        lo, hi = support_bounds(0.0, 1.0, gamma, horizon=horizon, margin=0.05)
        return lo, hi, f"GT: support_bounds(0, 1, gamma={gamma}, horizon={horizon}, margin=0.05)"
    s = float(BlueParams(alpha=mission.alpha, delta=mission.delta).sigma(np.asarray(x_b)).mean())
    lo = -2.0 * s if mission.bias == "none" else -s
    return lo, 2.0 * s, f"DA: [{lo / s:g}, 2] x mean(sigma_b) = {s:.4g} ppm"


def _c51_config(cfg: TrainConfig, env: SmogParallelEnv) -> Tuple[C51Config, str]:
    base = C51Config(**cfg.c51)
    if "v_min" in cfg.c51 or "v_max" in cfg.c51:
        return base, "given"
    lo, hi, rule = support_for(cfg.mission, env.x_b, env.grid.resolution, base.gamma)
    return base.replace(v_min=lo, v_max=hi), rule


# ============================================================================ small helpers
def _write_atomic(path: str, text: str) -> None:
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _rng_from_state(state: Dict[str, Any]) -> np.random.Generator:
    bg = getattr(np.random, state["bit_generator"])()
    bg.state = state
    return np.random.Generator(bg)


def _fingerprint(*arrays: np.ndarray) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def _mean(xs: Sequence[float]) -> float:
    return float(np.mean(xs)) if len(xs) else float("nan")


def _fmt(v) -> str:
    if isinstance(v, (bool, np.bool_)):
        return str(int(v))
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return f"{float(v):.6g}"


class _Team:
    """The env seen as N fixed rows: observations and masks of all drones, landed ones
    keeping the last observation they got (see "Landed drones" in the module doc)."""

    def __init__(self, env: SmogParallelEnv):
        self.env = env
        self.agents = list(env.possible_agents)
        n = len(self.agents)
        self.land = env.n_actions - 1
        self.obs = np.zeros((n, obs_dim(env.grid.n, n)), np.float32)
        self.mask = np.zeros((n, env.n_actions), np.bool_)

    def _take(self, obs_dict) -> None:
        for i, a in enumerate(self.agents):
            if a in obs_dict:
                self.obs[i] = obs_dict[a]["observation"]
                self.mask[i] = obs_dict[a]["action_mask"].astype(np.bool_)

    def reset(self, seed: int) -> None:
        obs, _ = self.env.reset(seed=int(seed))
        self._take(obs)

    def live(self) -> np.ndarray:
        return np.array([a in self.env.agents for a in self.agents])

    def step(self, actions: np.ndarray):
        """One slot; returns rewards (N,), dones (N,), truncated (N,), info of a live drone.
        Landed drones' rows: reward 0, done True (absorbing)."""
        live = self.live()
        obs, rew, term, trunc, infos = self.env.step(
            {a: int(actions[i]) for i, a in enumerate(self.agents) if live[i]})
        self._take(obs)
        n = len(self.agents)
        r, done, tr = np.zeros(n, np.float32), ~live, np.zeros(n, np.bool_)
        for i, a in enumerate(self.agents):
            if live[i]:
                r[i], done[i], tr[i] = rew[a], term[a], trunc[a]
        return r, done, tr, next(iter(infos.values()))


# ============================================================================ evaluation
def evaluate(env: SmogParallelEnv, policy, seeds: Sequence[int]) -> Dict[str, float]:
    """Play one episode per env seed with `policy`; mean/std of the final MAE(x_a) etc."""
    res = [run_episode(env, policy, seed=int(s)) for s in seeds]
    mae = np.array([r["mae_analysis"] for r in res])
    return {"eval_mae_mean": float(mae.mean()), "eval_mae_std": float(mae.std()),
            "eval_mae_background": float(np.mean([r["mae_background"] for r in res])),
            "eval_team_return": float(np.mean([r["team_return"] for r in res])),
            "eval_steps": float(np.mean([r["steps"] for r in res])),
            "eval_illegal": int(sum(r["illegal_actions"] for r in res)),
            "eval_mae_all": mae.tolist()}


def _baselines(cfg: TrainConfig, env: SmogParallelEnv, seeds: Sequence[int]) -> Dict[str, Any]:
    m = cfg.mission
    pols = {"random": RandomNavigation(seed=0), "lawnmower": Lawnmower(),
            "greedy_variance": GreedyVariance(m.alpha, m.delta, m.v0)}
    out: Dict[str, Any] = {"eval_seeds": list(map(int, seeds))}
    for name, pol in pols.items():
        e = evaluate(env, pol, seeds)
        out[name] = {"mae_mean": e["eval_mae_mean"], "mae_std": e["eval_mae_std"]}
        out["mae_background"] = e["eval_mae_background"]
    return out


# ============================================================================ metrics file
def read_metrics(path: str) -> List[Dict[str, float]]:
    """Rows of metrics.csv as dicts of floats (malformed lines, e.g. a crash mid-write, skipped)."""
    rows = []
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            try:
                rows.append({k: float(row[k]) for k in METRIC_COLUMNS})
            except (KeyError, TypeError, ValueError):
                continue
    return rows


def _truncate_metrics(path: str, step: int, eval_every: int) -> None:
    """Keep the rows a run resumed at `step` would have written itself: periodic rows up to
    `step` (an end-of-run row at a step that is not a multiple of eval_every is dropped)."""
    if not os.path.exists(path):
        return
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    keep = [METRIC_COLUMNS]
    for row in rows[1:]:
        try:
            s = int(float(row[0]))
        except (IndexError, ValueError):
            continue
        if len(row) == len(METRIC_COLUMNS) and s <= step and s % eval_every == 0:
            keep.append(row)
    _write_atomic(path, "".join(",".join(r) + "\n" for r in keep))


# ============================================================================ training
def train(cfg: TrainConfig, resume: bool = False, overwrite: bool = False,
          should_stop: Optional[Callable[[], bool]] = None,
          log: Callable[[str], None] = lambda s: print(s, flush=True)) -> Dict[str, Any]:
    """Train (or, with resume, continue training) the independent C51 learners.

    A fresh run refuses a folder that already holds a run (trainer state or checkpoint)
    unless overwrite, which first deletes that run's files.
    should_stop: polled once per step; when it returns True a checkpoint is written and
    training stops early (the CLI wires SIGINT/SIGTERM to it).
    Returns a summary dict (step, start_step, episodes, final/best eval MAE, file paths).
    """
    t_start = time.perf_counter()
    out = cfg.out
    paths = {k: os.path.join(out, v) for k, v in (
        ("checkpoint", CHECKPOINT_NAME), ("state", STATE_NAME), ("replay", REPLAY_NAME),
        ("metrics", METRICS_NAME), ("png", PLOT_NAME), ("baselines", BASELINES_NAME))}
    if not resume:
        if not overwrite and any(os.path.exists(paths[k]) for k in ("state", "checkpoint")):
            raise FileExistsError(f"{out} already holds a training run: resume it, pick another "
                                  f"out folder, or overwrite it")
        for p in paths.values():
            if os.path.exists(p):
                os.remove(p)
    os.makedirs(out, exist_ok=True)
    torch.set_num_threads(int(cfg.threads))

    env = SmogParallelEnv(cfg.mission)
    eval_env = SmogParallelEnv(cfg.mission)
    team = _Team(env)
    n_agents, n_actions, d = cfg.mission.n_drones, env.n_actions, team.obs.shape[1]
    c51, support_rule = _c51_config(cfg, env)
    eval_seeds = list(range(cfg.eval_seed, cfg.eval_seed + cfg.eval_episodes))
    m = cfg.mission
    log(f"[train] preset {cfg.preset}: mission n_drones={m.n_drones} budgets={m.budgets} m "
        f"alpha={m.alpha} delta={m.delta} /m bias={m.bias} K={m.K} v0={m.v0} scheme={m.scheme} "
        f"sensor_noise={m.sensor_noise} seed={m.seed}; MAE(x_b)={eval_env.assimilation.mae_background:.4f} ppm")
    log(f"[train] C51 lr={c51.lr:g} batch={c51.batch_size} buffer={c51.buffer_capacity} "
        f"gamma={c51.gamma} target_update={c51.target_update_period} atoms={c51.n_atoms} "
        f"support=[{c51.v_min:.4g}, {c51.v_max:.4g}] ({support_rule}) epsilon={c51.epsilon_start:g}"
        f"->{c51.epsilon_end:g}/{c51.epsilon_decay_steps} learning_starts={c51.learning_starts} "
        f"train_every={c51.train_every} hidden={c51.hidden}")
    log(f"[train] steps={cfg.total_steps} eval every {cfg.eval_every} on seeds "
        f"{eval_seeds[0]}..{eval_seeds[-1]}, checkpoint every {cfg.checkpoint_every} "
        f"(replay {'saved' if cfg.save_replay else 'not saved'}), device={cfg.device} "
        f"threads={cfg.threads} seed={cfg.seed} out={out}")

    metadata = {"trainer": "smog_planner.train", "mission": dataclasses.asdict(m),
                "support_rule": support_rule, "eval_seeds": eval_seeds}

    # ------------------------------------------------------------------ fresh or resumed state
    if not resume:
        seeds = np.random.SeedSequence([cfg.seed, 0x5306]).spawn(3)
        episode_rng, explore_rng = np.random.default_rng(seeds[0]), np.random.default_rng(seeds[1])
        learner = BatchedC51(n_agents, d, n_actions, c51, device=cfg.device, seed=cfg.seed)
        replay = MultiAgentReplayBuffer(n_agents, d, n_actions, c51.buffer_capacity,
                                        rng=np.random.default_rng(seeds[2]))
        step, episodes, wall0 = 0, 0, 0.0
        acc = _new_acc()
        ep = {"seed": int(episode_rng.integers(2 ** 31)), "actions": [],
              "returns": [0.0] * n_agents, "team_return": 0.0}
        team.reset(ep["seed"])
        with open(paths["metrics"], "w") as f:
            f.write(",".join(METRIC_COLUMNS) + "\n")
    else:
        st = _load_state(paths["state"], cfg)
        step, episodes, wall0, acc, ep = (st["step"], st["episodes"], st["wall_time_s"],
                                          st["acc"], st["episode"])
        episode_rng = _rng_from_state(st["episode_rng"])
        explore_rng = _rng_from_state(st["explore_rng"])
        learner = BatchedC51.load(paths["checkpoint"], cfg.device, n_agents=n_agents, obs_dim=d,
                                  n_actions=n_actions, config=c51)
        if learner.env_step != step:
            raise CheckpointError(f"{out}: checkpoint set is inconsistent: {CHECKPOINT_NAME} is at "
                                  f"step {learner.env_step}, {STATE_NAME} at step {step}")
        if st["replay_saved"]:
            replay = MultiAgentReplayBuffer.load(paths["replay"], expect=dict(
                n_agents=n_agents, obs_dim=d, n_actions=n_actions, capacity=c51.buffer_capacity))
            if replay.total_added != step:
                raise CheckpointError(f"{out}: checkpoint set is inconsistent: {REPLAY_NAME} holds "
                                      f"{replay.total_added} transitions, {STATE_NAME} is at step {step}")
        else:
            replay = MultiAgentReplayBuffer(n_agents, d, n_actions, c51.buffer_capacity,
                                            rng=np.random.default_rng([cfg.seed, step]))
            log(f"[train] WARNING: no replay buffer in the checkpoint: resuming at step {step} "
                f"with an empty buffer (not an exact resume; updates pause for "
                f"{c51.learning_starts} steps)")
        # Rebuild the episode in flight: same env seed, same joint actions.
        team.reset(ep["seed"])
        for a in ep["actions"]:
            team.step(np.asarray(a, np.int64))
        if _fingerprint(team.obs, team.mask) != st["fingerprint"]:
            raise CheckpointError(f"{out}: the episode in flight does not replay to the saved "
                                  f"observations (env or scenario changed since the checkpoint?)")
        _truncate_metrics(paths["metrics"], step, cfg.eval_every)
        log(f"[train] resumed at step {step} (episode {episodes}, {wall0 / 60:.1f} min so far)")
    learner.metadata = dict(metadata)
    start_step = step

    baselines = None
    if cfg.baselines:
        if os.path.exists(paths["baselines"]):
            with open(paths["baselines"]) as f:
                baselines = json.load(f)
        else:
            baselines = _baselines(cfg, eval_env, eval_seeds)
            _write_atomic(paths["baselines"], json.dumps(baselines, indent=1))
        log("[train] baselines on the eval episodes: " + ", ".join(
            f"{k} {v['mae_mean']:.4f}" for k, v in baselines.items() if isinstance(v, dict)))

    def wall() -> float:
        return wall0 + time.perf_counter() - t_start

    def checkpoint() -> None:
        learner.env_step = step
        learner.metadata["step"] = step
        if cfg.save_replay:
            replay.save(paths["replay"])
        learner.save(paths["checkpoint"])
        state = {"format": STATE_FORMAT, "version": STATE_VERSION, "step": step,
                 "episodes": episodes, "wall_time_s": wall(), "config": cfg.to_dict(),
                 "replay_saved": bool(cfg.save_replay), "acc": acc, "episode": ep,
                 "episode_rng": episode_rng.bit_generator.state,
                 "explore_rng": explore_rng.bit_generator.state,
                 "fingerprint": _fingerprint(team.obs, team.mask)}
        _write_atomic(paths["state"], json.dumps(state))

    rate_t, rate_s = time.perf_counter(), step

    def evaluation(final: bool) -> None:
        nonlocal rate_t, rate_s, acc
        e = evaluate(eval_env, LearnedPolicy(learner, epsilon=0.0), eval_seeds)
        row = {"step": step, "episodes": episodes, "train_steps": learner.train_step,
               "epsilon": acc["epsilon"], "mean_return": _mean(acc["returns"]),
               "team_return": _mean(acc["team_returns"]), "train_mae": _mean(acc["maes"]),
               "loss": acc["loss_sum"] / acc["n_updates"] if acc["n_updates"] else float("nan"),
               "q_taken": acc["q_sum"] / acc["n_updates"] if acc["n_updates"] else float("nan"),
               **{k: e[k] for k in METRIC_COLUMNS if k in e}, "wall_time_s": wall()}
        with open(paths["metrics"], "a") as f:
            f.write(",".join(_fmt(row[k]) for k in METRIC_COLUMNS) + "\n")
        now = time.perf_counter()  # speed over the steps since the previous row
        sps = (step - rate_s) / max(now - rate_t, 1e-9)
        eta = (cfg.total_steps - step) / sps if sps > 0 and step > rate_s else float("nan")
        rate_t, rate_s = now, step
        log(f"[train] step {step:>7d}/{cfg.total_steps}  ep {episodes:>5d}  eps {row['epsilon']:.2f}"
            f"  loss {row['loss']:.4f}  ret/agent {row['mean_return']:.3f}  train MAE "
            f"{row['train_mae']:.3f}  eval MAE {e['eval_mae_mean']:.4f} +- {e['eval_mae_std']:.4f}"
            f" (x_b {e['eval_mae_background']:.3f})  {row['wall_time_s'] / 60:.1f} min"
            f"  {sps:.0f} steps/s" + ("" if math.isnan(eta) else f"  ETA {eta / 60:.1f} min"))
        if not final:  # an end-of-run row leaves the accumulators (resume stays exact)
            acc = _new_acc()

    if step == 0 and not resume:
        evaluation(final=False)

    # ------------------------------------------------------------------ the loop
    stopped, last_checkpoint = False, None
    while step < cfg.total_steps:
        if should_stop is not None and should_stop():
            stopped = True
            break
        eps = 1.0 if step < c51.learning_starts else c51.epsilon(step)
        obs, mask = team.obs.copy(), team.mask.copy()
        live = team.live()
        actions = learner.act(obs, mask, eps, explore_rng)
        actions[~live] = team.land
        rewards, dones, truncated, info = team.step(actions)
        replay.add(obs, actions, rewards, team.obs, team.mask, dones, truncated)
        step += 1
        acc["epsilon"] = eps
        ep["actions"].append(actions.tolist())
        for i in np.flatnonzero(live):
            ep["returns"][i] += float(rewards[i])
        ep["team_return"] += float(info["team_reward"])

        if replay.size >= c51.learning_starts and step % c51.train_every == 0:
            u = learner.update(replay.sample(c51.batch_size))
            acc["loss_sum"] += float(np.mean(u["loss"]))
            acc["q_sum"] += float(np.mean(u["q_taken"]))
            acc["n_updates"] += 1

        if not env.agents:  # every drone landed: episode over, new random start cells
            episodes += 1
            acc["returns"].append(float(np.mean(ep["returns"])))
            acc["team_returns"].append(ep["team_return"])
            acc["maes"].append(float(info["mae_analysis"]))
            ep = {"seed": int(episode_rng.integers(2 ** 31)), "actions": [],
                  "returns": [0.0] * n_agents, "team_return": 0.0}
            team.reset(ep["seed"])

        if step % cfg.eval_every == 0:
            evaluation(final=False)
        if step % cfg.checkpoint_every == 0:
            checkpoint()
            last_checkpoint = step

    if step % cfg.eval_every != 0:
        evaluation(final=True)
    if last_checkpoint != step:
        checkpoint()
    plot_curves(paths["metrics"], paths["png"])
    rows = read_metrics(paths["metrics"])
    best = min(rows, key=lambda r: r["eval_mae_mean"]) if rows else None
    summary = {"step": step, "start_step": start_step, "episodes": episodes, "stopped": stopped,
               "train_steps": learner.train_step, "wall_time_s": wall(),
               "final_eval_mae": rows[-1]["eval_mae_mean"] if rows else float("nan"),
               "final_eval_mae_std": rows[-1]["eval_mae_std"] if rows else float("nan"),
               "best_eval_mae": best["eval_mae_mean"] if best else float("nan"),
               "best_step": int(best["step"]) if best else -1,
               "mae_background": rows[-1]["eval_mae_background"] if rows else float("nan"),
               "baselines": baselines, **paths}
    base_txt = "" if not baselines else "; " + ", ".join(
        f"{k} {v['mae_mean']:.3f}" for k, v in baselines.items() if isinstance(v, dict))
    log(f"[train] {'stopped' if stopped else 'done'}: {step} steps ({step - start_step} this run), "
        f"{episodes} episodes, {learner.train_step} updates, {summary['wall_time_s'] / 60:.1f} min; "
        f"eval MAE {summary['final_eval_mae']:.4f} +- {summary['final_eval_mae_std']:.4f} ppm "
        f"(best {summary['best_eval_mae']:.4f} at step {summary['best_step']}; x_b "
        f"{summary['mae_background']:.3f}{base_txt}); checkpoint {paths['checkpoint']}")
    return summary


def _new_acc() -> Dict[str, Any]:
    return {"loss_sum": 0.0, "q_sum": 0.0, "n_updates": 0, "returns": [], "team_returns": [],
            "maes": [], "epsilon": float("nan")}


def _load_state(path: str, cfg: TrainConfig) -> Dict[str, Any]:
    """The trainer state of a run to resume, checked against the config it is resumed with."""
    try:
        with open(path) as f:
            st = json.load(f)
    except FileNotFoundError:
        raise CheckpointError(f"{path}: no trainer state to resume from (train without "
                              f"--resume first)") from None
    except (OSError, ValueError) as e:
        raise CheckpointError(f"{path}: unreadable or corrupt trainer state ({e})") from e
    if not isinstance(st, dict) or st.get("format") != STATE_FORMAT:
        raise CheckpointError(f"{path}: not a trainer state file")
    if st.get("version") != STATE_VERSION:
        raise CheckpointError(f"{path}: trainer state version {st.get('version')} is not "
                              f"supported (expected {STATE_VERSION})")
    try:
        saved = TrainConfig.from_dict(st["config"]).to_dict()
        for k in ("step", "episodes", "wall_time_s", "acc", "episode", "episode_rng",
                  "explore_rng", "fingerprint", "replay_saved"):
            st[k]
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"{path}: incomplete trainer state ({type(e).__name__}: {e})") from e
    now = cfg.to_dict()
    diff = {k: (saved[k], now[k]) for k in saved if k not in RESUMABLE_FIELDS and saved[k] != now[k]}
    if diff:
        raise CheckpointError(f"{path}: cannot resume with a different run definition "
                              f"(checkpoint, now): {diff}")
    return st


def saved_config(out: str) -> TrainConfig:
    """The TrainConfig of the run checkpointed in `out` (for `--resume` without repeating it)."""
    path = os.path.join(out, STATE_NAME)
    try:
        with open(path) as f:
            return TrainConfig.from_dict(json.load(f)["config"]).replace(out=out)
    except FileNotFoundError:
        raise CheckpointError(f"{path}: no trainer state to resume from") from None
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise CheckpointError(f"{path}: unreadable or corrupt trainer state ({e})") from e


# ============================================================================ plots
def plot_curves(metrics_csv: str, png: str, baselines: Optional[Dict[str, Any]] = None) -> str:
    """Training curves: eval MAE(x_a) vs step (mean +- std band) with MAE(x_b) and the
    baselines (read from baselines.json next to the CSV unless given) as horizontal lines;
    below, the training loss and the per-agent return.  Returns the png path."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker  # noqa: F401  (matplotlib.ticker below)

    rows = read_metrics(metrics_csv)
    if baselines is None:
        bpath = os.path.join(os.path.dirname(os.path.abspath(metrics_csv)), BASELINES_NAME)
        if os.path.exists(bpath):
            with open(bpath) as f:
                baselines = json.load(f)
    col = lambda k: np.array([r[k] for r in rows])  # noqa: E731
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(8, 7), sharex=True,
                                  gridspec_kw={"height_ratios": [3, 1.3]})
    if rows:
        s, mu, sd = col("step"), col("eval_mae_mean"), col("eval_mae_std")
        ax.plot(s, mu, "-o", ms=3, color="C0", label="C51 greedy (eval mean)")
        ax.fill_between(s, mu - sd, mu + sd, color="C0", alpha=0.25, label="± std over eval episodes")
        ax.axhline(rows[-1]["eval_mae_background"], color="k", ls="--", lw=1,
                   label=f"MAE(x_b) = {rows[-1]['eval_mae_background']:.3f}")
        colours = {"random": "tab:red", "lawnmower": "tab:orange", "greedy_variance": "tab:green"}
        for name, v in sorted((baselines or {}).items()):
            if isinstance(v, dict) and "mae_mean" in v:
                ax.axhline(v["mae_mean"], color=colours.get(name, "tab:gray"), ls=":", lw=1.5,
                           label=f"{name} = {v['mae_mean']:.3f}")
        ax.set_yscale("log")
        ax.yaxis.set_major_locator(matplotlib.ticker.LogLocator(subs=(1.0, 2.0, 5.0)))
        ax.yaxis.set_major_formatter(matplotlib.ticker.FormatStrFormatter("%.3g"))
        ax.yaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax2.plot(s, col("loss"), color="tab:purple")
        ax2.set_ylabel("train loss", color="tab:purple")
        ax3 = ax2.twinx()
        ax3.plot(s, col("mean_return"), color="tab:olive")
        ax3.set_ylabel("return / agent", color="tab:olive")
    ax.set_ylabel("final MAE of x_a (ppm)")
    folder = os.path.dirname(os.path.abspath(metrics_csv))
    title = f"Eval MAE vs training step ({os.path.basename(folder)})"
    try:  # the mission, when the run's trainer state is next to the CSV
        with open(os.path.join(folder, STATE_NAME)) as f:
            mc = json.load(f)["config"]["mission"]
        title += (f"\nN={mc['n_drones']}, B={mc['budgets']} m, alpha={mc['alpha']}, "
                  f"delta={mc['delta']}/m, bias={mc['bias']}, scheme={mc['scheme']}")
    except (OSError, ValueError, KeyError, TypeError):
        pass
    ax.set_title(title, fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="upper right")
    ax2.set_xlabel("env step")
    ax2.grid(True, alpha=0.3)
    fig.tight_layout()
    tmp = png + ".tmp.png"
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, png)
    return png


# ============================================================================ CLI
def _parse_value(text: str):
    try:
        return json.loads(text)
    except ValueError:
        return text


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="python -m smog_planner.train", description=(
        "Train the independent C51 drone policies offline (paper III.C / Table I)."))
    p.add_argument("--preset", choices=sorted(PRESETS), default=None,
                   help="labelled configuration (default: paper; with --resume: the checkpoint's)")
    p.add_argument("--out", default=None, help="output folder (default runs/<preset>)")
    p.add_argument("--resume", action="store_true",
                   help="continue the run checkpointed in --out (its config unless overridden)")
    p.add_argument("--overwrite", action="store_true",
                   help="start afresh even if --out holds a run (deletes its files)")
    g = p.add_argument_group("mission")
    g.add_argument("--scheme", choices=SCHEMES)
    g.add_argument("--n-drones", type=int)
    g.add_argument("--budget", type=float, help="B_max per drone (m)")
    g.add_argument("--alpha", type=float)
    g.add_argument("--delta", type=float, help="correlation decay (1/m)")
    g.add_argument("--bias", choices=BIASES)
    g.add_argument("--mission-seed", type=int, help="the background's seed")
    g = p.add_argument_group("training")
    g.add_argument("--steps", type=int, help="total env steps")
    g.add_argument("--lr", type=float)
    g.add_argument("--batch-size", type=int)
    g.add_argument("--epsilon", type=float, help="constant exploration rate")
    g.add_argument("--c51", action="append", default=[], metavar="KEY=VALUE",
                   help="any C51Config override, e.g. --c51 v_max=20 --c51 epsilon_decay_steps=50000")
    g.add_argument("--eval-every", type=int)
    g.add_argument("--eval-episodes", type=int)
    g.add_argument("--checkpoint-every", type=int)
    g.add_argument("--save-replay", action="store_true", default=None,
                   help="save the replay buffer with each checkpoint (exact resume; big)")
    g.add_argument("--no-baselines", dest="baselines", action="store_false", default=None)
    g.add_argument("--seed", type=int)
    g.add_argument("--device", default=None, help="cpu | cuda")
    g.add_argument("--threads", type=int, help="torch threads (default 1)")
    a = p.parse_args(argv)

    try:
        if a.resume:
            if a.out is None:
                p.error("--resume needs --out")
            if a.preset is not None:
                p.error("--preset cannot be combined with --resume (the run's own config is used)")
            try:
                cfg = saved_config(a.out)
            except CheckpointError as e:
                print(f"[train] error: {e}", file=sys.stderr, flush=True)
                return 2
        else:
            cfg = preset(a.preset or "paper")
            cfg = cfg.replace(out=a.out or cfg.out)
        mission = {k: v for k, v in (("scheme", a.scheme), ("n_drones", a.n_drones),
                                     ("budgets", a.budget), ("alpha", a.alpha), ("delta", a.delta),
                                     ("bias", a.bias), ("seed", a.mission_seed)) if v is not None}
        c51 = dict(cfg.c51)
        c51.update({k: v for k, v in (("lr", a.lr), ("batch_size", a.batch_size)) if v is not None})
        if a.epsilon is not None:
            c51.update(epsilon_start=a.epsilon, epsilon_end=a.epsilon, epsilon_decay_steps=0)
        for kv in a.c51:
            if "=" not in kv:
                p.error(f"--c51 expects KEY=VALUE, got {kv!r}")
            k, v = kv.split("=", 1)
            c51[k.strip()] = _parse_value(v)
        changes = {k: v for k, v in (
            ("total_steps", a.steps), ("eval_every", a.eval_every),
            ("eval_episodes", a.eval_episodes), ("checkpoint_every", a.checkpoint_every),
            ("save_replay", a.save_replay), ("baselines", a.baselines), ("seed", a.seed),
            ("device", a.device), ("threads", a.threads)) if v is not None}
        if mission:
            changes["mission"] = dataclasses.replace(cfg.mission, **mission)
        cfg = cfg.replace(c51=c51, **changes)
    except ValueError as e:
        p.error(str(e))

    stop = {"flag": False}

    def request_stop(signum, frame):
        if stop["flag"]:  # second signal: give up at once
            raise KeyboardInterrupt
        stop["flag"] = True
        print(f"[train] signal {signum}: checkpointing and stopping after this step "
              f"(again to abort)", flush=True)

    old = {s: signal.signal(s, request_stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        summary = train(cfg, resume=a.resume, overwrite=a.overwrite,
                        should_stop=lambda: stop["flag"])
    except (CheckpointError, FileExistsError) as e:
        print(f"[train] error: {e}", file=sys.stderr, flush=True)
        return 2
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    return 130 if summary["stopped"] else 0


if __name__ == "__main__":
    sys.exit(main())
