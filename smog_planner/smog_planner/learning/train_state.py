"""The offline trainer's state besides the learner (train.py), and its checkpoint set: what
trainer_state.json holds, and resuming from the set.

Checkpoints (every checkpoint_every steps and at the end) are a *set*: replay.npz (if
save_replay), checkpoint.pt, then trainer_state.json, each written atomically
(checkpoint.write_atomic).  The state names the step; on resume the learner's env_step and
the buffer's total_added must agree with it, otherwise CheckpointError (a crash between the
writes).  A checkpoint may fall mid-episode: the state keeps the episode's start cells and
the joint actions so far, and resume replays them as the same env episode (the env is
deterministic given those), checked against a `fingerprint` of the observations.  With the
buffer saved, a resumed run is bit-identical to an uninterrupted one on CPU; without it,
resume starts from an empty buffer (learning pauses until it holds learning_starts
transitions again) and says so.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from smog_common.mission import random_start_cells

from .c51 import BatchedC51
from .c51_config import C51Config
from .checkpoint import CheckpointError, check_format, restore_rng, write_atomic
from .learner import Learner
from .replay_buffer import MultiAgentReplayBuffer
from .train_config import RESUMABLE_FIELDS, TrainConfig
from .train_files import CHECKPOINT_NAME, REPLAY_NAME, STATE_NAME, RunFiles

__all__ = ["STATE_FORMAT", "STATE_VERSION", "TrainingEpisode", "RowAccumulator", "LoopState",
           "fingerprint", "write_state", "load_state", "load_net", "load_replay",
           "saved_config"]

STATE_FORMAT = "smog_planner.train.TrainerState"
STATE_VERSION = 2  # 2: episodes by start cells, one explore RNG state per agent


def fingerprint(*arrays: np.ndarray) -> str:
    """SHA-256 of the arrays' bytes: the observations a replayed episode must reach again."""
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def _mean(xs: Sequence[float]) -> float:
    return float(np.mean(xs)) if len(xs) else float("nan")


# ============================================================================ loop state
@dataclass
class TrainingEpisode:
    """The training episode in flight; its start cells and joint actions replay it on resume."""

    start_cells: list[int]
    actions: list[list[int]]
    returns: list[float]     # per agent, undiscounted, live slots only
    team_return: float

    @classmethod
    def start(cls, rng: np.random.Generator, n_cells: int, n_agents: int) -> TrainingEpisode:
        """The next episode, its start cells drawn as the assimilator's Coordinator does."""
        return cls(random_start_cells(rng, n_cells, n_agents).tolist(), [], [0.0] * n_agents,
                   0.0)


@dataclass
class RowAccumulator:
    """What the next metrics row averages: the updates and episodes since the previous row."""

    loss_sum: float = 0.0
    q_sum: float = 0.0
    n_updates: int = 0
    returns: list[float] = field(default_factory=list)       # mean over agents, per episode
    team_returns: list[float] = field(default_factory=list)
    maes: list[float] = field(default_factory=list)
    epsilon: float = float("nan")                            # of the last step

    def add_update(self, u: dict[str, Any]) -> None:
        self.loss_sum += float(np.mean(u["loss"]))
        self.q_sum += float(np.mean(u["q_taken"]))
        self.n_updates += 1

    def add_episode(self, ep: TrainingEpisode, mae: float) -> None:
        self.returns.append(float(np.mean(ep.returns)))
        self.team_returns.append(ep.team_return)
        self.maes.append(mae)

    def row(self) -> dict[str, float]:
        n = self.n_updates
        return {"epsilon": self.epsilon, "mean_return": _mean(self.returns),
                "team_return": _mean(self.team_returns), "train_mae": _mean(self.maes),
                "loss": self.loss_sum / n if n else float("nan"),
                "q_taken": self.q_sum / n if n else float("nan")}


@dataclass
class LoopState:
    """The training loop's state besides the learner: what trainer_state.json restores."""

    episodes: int                       # training episodes finished
    wall_before: float                  # training wall time of the earlier sessions (s)
    episode: TrainingEpisode
    tally: RowAccumulator               # towards the next metrics row
    episode_rng: np.random.Generator    # start cells of the training episodes


# ============================================================================ the state file
def write_state(path: str, cfg: TrainConfig, state: LoopState, learner: Learner,
                wall_time: float, obs_fingerprint: str) -> None:
    """Write trainer_state.json, which names the learner's step and so completes the set;
    obs_fingerprint: `fingerprint` of the training env's observations and masks now."""
    doc = {"format": STATE_FORMAT, "version": STATE_VERSION, "step": learner.steps,
           "episodes": state.episodes, "wall_time_s": wall_time,
           "config": cfg.to_dict(), "replay_saved": bool(cfg.save_replay),
           "replay_added": learner.replay.total_added,
           "acc": dataclasses.asdict(state.tally), "episode": dataclasses.asdict(state.episode),
           "episode_rng": state.episode_rng.bit_generator.state,
           "explore_rngs": learner.rng_states(), "fingerprint": obs_fingerprint}
    write_atomic(path, json.dumps(doc))


def _read_state(path: str) -> dict[str, Any]:
    try:
        with open(path) as f:
            st = json.load(f)
    except FileNotFoundError:
        raise CheckpointError(f"{path}: no trainer state to resume from (train without "
                              f"--resume first)") from None
    except (OSError, ValueError) as e:
        raise CheckpointError(f"{path}: unreadable or corrupt trainer state ({e})") from e
    check_format(st, path, STATE_FORMAT, STATE_VERSION, "trainer state")
    return st


def load_state(path: str, cfg: TrainConfig) -> tuple[dict[str, Any], LoopState]:
    """The trainer state of a run to resume, checked against the config it is resumed with."""
    st = _read_state(path)
    try:
        missing = {"step", "replay_saved", "fingerprint", "explore_rngs"} - set(st)
        if missing:
            raise KeyError(sorted(missing))
        saved = TrainConfig.from_dict(st["config"]).to_dict()
        state = LoopState(int(st["episodes"]), float(st["wall_time_s"]),
                          TrainingEpisode(**st["episode"]), RowAccumulator(**st["acc"]),
                          restore_rng(st["episode_rng"], path))
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"{path}: incomplete trainer state ({type(e).__name__}: {e})") from e
    now = cfg.to_dict()
    diff = {k: (saved[k], now[k]) for k in saved
            if k not in RESUMABLE_FIELDS and saved[k] != now[k]}
    if diff:
        raise CheckpointError(f"{path}: cannot resume with a different run definition "
                              f"(checkpoint, now): {diff}")
    return st, state


def saved_config(out: str) -> TrainConfig:
    """The TrainConfig of the run checkpointed in `out` (for `--resume` without repeating it)."""
    path = os.path.join(out, STATE_NAME)
    st = _read_state(path)
    try:
        return TrainConfig.from_dict(st["config"]).replace(out=out)
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"{path}: unreadable or corrupt trainer state ({e})") from e


# ============================================================================ the rest of the set
def load_net(files: RunFiles, cfg: TrainConfig, c51: C51Config, dims: tuple[int, int, int],
             step: int) -> BatchedC51:
    """The learners of the checkpoint set, which must be at the state's `step`; `dims`:
    (n_agents, obs_dim, n_actions) they must have."""
    n, d, a = dims
    net = BatchedC51.load(files.checkpoint, cfg.device, n_agents=n, obs_dim=d, n_actions=a,
                          config=c51)
    if net.env_step != step:
        raise CheckpointError(f"{cfg.out}: checkpoint set is inconsistent: {CHECKPOINT_NAME} "
                              f"is at step {net.env_step}, {STATE_NAME} at step {step}")
    return net


def load_replay(files: RunFiles, cfg: TrainConfig, c51: C51Config, dims: tuple[int, int, int],
                added: int, saved: bool, log: Callable[[str], None]) -> MultiAgentReplayBuffer:
    """The buffer of the checkpoint set, which must hold the `added` transitions the state
    counts (the steps, unless the run started from an init_checkpoint's step); a new, empty
    one when the set has none (`saved` False)."""
    n, d, a = dims
    step = added
    if not saved:
        log(f"[train] WARNING: no replay buffer in the checkpoint: resuming at step {step} "
            f"with an empty buffer (not an exact resume; updates pause for "
            f"{c51.learning_starts} steps)")
        # new sampling streams, per agent (not an exact resume anyway)
        return MultiAgentReplayBuffer(n, d, a, c51.buffer_capacity,
                                      [np.random.default_rng([cfg.seed, step, i])
                                       for i in range(n)])
    replay = MultiAgentReplayBuffer.load(files.replay, expect=dict(
        n_agents=n, obs_dim=d, n_actions=a, capacity=c51.buffer_capacity))
    if replay.total_added != added:
        raise CheckpointError(f"{cfg.out}: checkpoint set is inconsistent: {REPLAY_NAME} holds "
                              f"{replay.total_added} transitions, {STATE_NAME} counts {added}")
    return replay
