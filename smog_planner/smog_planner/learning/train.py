"""Offline trainer of the independent C51 learners (paper III.C, V.A, Table I).

    python -m smog_planner.learning.train_cli --preset quick --out runs/quick  # seconds, for CI
    python -m smog_planner.learning.train_cli --preset paper --out runs/paper  # Table I, 1e5 steps
    python -m smog_planner.learning.train_cli --preset paper --out runs/paper --resume \
        --steps 200000
    python -m smog_planner.learning.train_cli --preset paper --out runs/a07 --alpha 0.7 \
        --scheme equal_split

Read top to bottom like a CleanRL script: the env as N rows (`TeamRows`), evaluation, the
session's `Setup`, then `Trainer` (`fresh` / `resume`, `step`, `evaluate`, `save`, `run`)
and `train`, which runs one.  The config and presets are train_config.py, the per-step
learning schedule learner.Learner, the loop's state and the checkpoint set train_state.py;
the command line is train_cli.py, the plots train_plots.py and the files' names
train_files.py.  Outputs in --out:

    metrics.csv         one row per evaluation (columns: METRIC_COLUMNS)
    curves.png          eval MAE(x_a) vs step (mean +- std band), MAE(x_b) line, baselines
    baselines.json      random / lawnmower / greedy-variance MAE on the same eval episodes
    checkpoint.pt       the learners (BatchedC51.save; load with make_policy('greedy', ...))
    trainer_state.json  step, episode, RNG states, the episode in flight, metric accumulators
    replay.npz          the replay buffer (only with save_replay: ~3 kB per step, 3 drones)

One training step = one joint env step of the team: every drone acts (epsilon-greedy over
its legal actions), the env flies the slot, the joint transition goes into the replay
buffer, and all N learners take one C51 update every `train_every` steps once the buffer
holds `learning_starts` transitions.  total_steps counts env steps, not updates (the quick
preset's 300 steps with learning_starts 100 make 201 updates); as in TF-Agents' C51 tutorial,
one collect step per training iteration.

Choices the paper leaves open (on top of those documented in c51_config.py)
---------------------------------------------------------------------------
* Episodes: each starts from new random distinct cells (paper III.C), drawn as the ROS
  assimilator's Coordinator draws them: random_start_cells(episode_rng, n_cells, N) per
  episode from episode_rng = default_rng(mission.seed), and training episode k is env
  episode k (env.episode, which keys the drones' sensor noise as the nodes' episode counter
  does).  So the in-process trainer flies exactly the episodes an online training over ROS
  2 of the same mission flies.  The background x_b is the mission's (one simulated map per
  mission, as the paper).
* Random streams: all per agent (learner.agent_streams, c51_config.agent_init_seed): initial
  weights, epsilon-greedy draws and replay sampling of drone i depend on (seed, i) only, and
  a drone draws nothing once landed.  A drone's policy node training its own 1-agent learner
  from the same transitions therefore acts and learns exactly as its row here.
* Plumes: one scenario for the whole run, or with scenario 'plume:train' a training plume
  of the family per episode (family.episode_plumes, its own stream: the start cells stay the
  Coordinator's), evaluated on the held-out plumes.  Cell-feature learners (preset cells)
  see features.CellFeatures instead of the env's observation and choose in turn
  (features.act_in_turn); a drone's stored observation is the one it chose from, its next
  observation the one computed before its teammates' next picks.
* Warm-up: the first `learning_starts` steps act uniformly at random over the legal actions
  (epsilon = 1; TF-Agents' tutorial collects them with a random policy, CleanRL's epsilon
  starts at 1); then epsilon = C51Config.epsilon(step) (TF-Agents default: constant 0.1).
* Landed drones.  The env drops an agent once it lands, but the learners and the buffer are
  batched over all N drones and store a row for every agent at every slot.  A landed drone
  takes the land action without drawing (Learner.act with live), and its row is stored as an
  *absorbing* transition:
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
    GT rewards (gt_*; dimensionless, eq. 10): each slot's team reward is <= 1 and >= 0 once
    the analysis beats the background, and a drone flies at most T = floor(B_max /
    resolution) + 1 slots, so support_bounds(0, 1, gamma, horizon=T, margin=0.05).
  v_min / v_max given in the C51 overrides replace the rule.
* Checkpoints (every checkpoint_every steps and at the end) are a *set* of files, written
  and resumed as one, mid-episode too: train_state.py.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Optional

import numpy as np
import torch

from smog_drone_sim.family import episode_plumes, family_plume, family_seeds
from smog_drone_sim.scenario import mission_background, scenario_from

from ..env import SmogParallelEnv
from ..observation import obs_dim
from ..planners.features import N_FEATURES, CellFeatures, act_in_turn
from ..planners.policies import LearnedPolicy
from ..planners.team_view import view_from_env
from .c51 import BatchedC51
from .c51_config import C51Config
from .checkpoint import CheckpointError, write_atomic
from .evaluation import evaluate, team_baselines
from .learner import Learner, agent_streams
from .train_config import (
    TRAIN_PRESETS,
    TrainConfig,
    c51_config,
    mean_sigma_b,
    preset,
    support_for,
)
from .train_files import METRIC_COLUMNS, RunFiles, read_metrics, truncate_metrics
from .train_plots import plot_curves
from .train_state import (
    LoopState,
    RowAccumulator,
    TrainingEpisode,
    fingerprint,
    load_net,
    load_replay,
    load_state,
    write_state,
)

__all__ = ["TrainConfig", "TRAIN_PRESETS", "preset", "Trainer", "train", "support_for",
           "read_metrics", "METRIC_COLUMNS", "CheckpointError"]


# ============================================================================ small helpers
def _fmt(v) -> str:
    if isinstance(v, (bool, np.bool_, int, np.integer)):
        return str(int(v))
    return f"{float(v):.6g}"


def _print(s: str) -> None:
    print(s, flush=True)


class TeamRows:
    """The env seen as N fixed rows: observations and masks of all drones, landed ones
    keeping the last observation they got (see "Landed drones" in the module doc).

    features: None for the env's observations, else features.CellFeatures (computed from
    the slot's TeamView). reward_norm: rewards divided by the episode's mean(sigma(x_b)).
    """

    def __init__(self, env: SmogParallelEnv, features=None, reward_norm: bool = False):
        self.env, self.features, self.reward_norm = env, features, reward_norm
        self.agents = list(env.possible_agents)
        n = len(self.agents)
        self.land = env.n_actions - 1
        width = obs_dim(env.grid.n, n) if features is None else env.n_actions * N_FEATURES
        self.obs = np.zeros((n, width), np.float32)
        self.mask = np.zeros((n, env.n_actions), np.bool_)
        self.scale = 1.0
        self.view = None  # the slot's TeamView, kept for cell-feature learners

    def _take(self, obs_dict) -> None:
        if self.features is not None:  # the slot's view: the features of its acting too
            self.view = view_from_env(self.env)
        feats = None if self.features is None else self.features(self.view)
        for i, a in enumerate(self.agents):
            if a in obs_dict:
                self.obs[i] = obs_dict[a]["observation"] if feats is None else feats[i]
                self.mask[i] = obs_dict[a]["action_mask"].astype(np.bool_)

    def reset(self, start_cells: Sequence[int], episode: int) -> None:
        """Start training episode `episode` from `start_cells` as env episode `episode` (a
        plain reset advances the env's counter by one: it is set first, so that a resumed
        run, whose env is new, continues the count too)."""
        self.env.episode = episode - 1
        obs, _ = self.env.reset(options={"start_cells": start_cells})
        if self.reward_norm:
            self.scale = mean_sigma_b(self.env.config, self.env.x_b)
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
                r[i], done[i], tr[i] = rew[a] / self.scale, term[a], trunc[a]
        return r, done, tr, next(iter(infos.values()))


# ============================================================================ evaluation
# ============================================================================ session
@dataclass
class Setup:
    """What a session builds from its TrainConfig before the learner: envs, the C51 config
    with its support, the files."""

    cfg: TrainConfig
    files: RunFiles
    team: TeamRows               # the training env as N rows
    eval_env: SmogParallelEnv
    c51: C51Config
    support_rule: str
    eval_seeds: list[int]
    t_start: float               # perf_counter at the start of this session
    eval_scenarios: Optional[list] = None  # the plume of each eval seed (a plume family)

    @classmethod
    def build(cls, cfg: TrainConfig, log: Callable[[str], None]) -> Setup:
        t_start = time.perf_counter()
        os.makedirs(cfg.out, exist_ok=True)
        torch.set_num_threads(int(cfg.threads))
        seeds = list(range(cfg.eval_seed, cfg.eval_seed + cfg.eval_episodes))
        grid = cfg.mission.grid
        plumes = episode_plumes(cfg.scenario, cfg.mission.seed, grid)
        if plumes is None:
            scenario = scenario_from(cfg.scenario, grid)
            env, eval_env = (SmogParallelEnv(cfg.mission, scenario) for _ in range(2))
            eval_scenarios, x_b = None, env.x_b
        else:  # a plume per training episode; evaluated on the held-out plumes
            env = SmogParallelEnv(cfg.mission, plumes(0), scenarios=plumes)
            eval_scenarios = [family_plume("heldout", j % len(family_seeds("heldout")), grid)
                              for j in range(len(seeds))]
            eval_env = SmogParallelEnv(cfg.mission, eval_scenarios[0])
            # the atoms cover the family's typical return: sigma over many plumes' x_b
            x_b = np.concatenate([mission_background(plumes(k), cfg.mission) for k in range(20)])
        if cfg.init_checkpoint:  # its settings (atoms' support included) go on
            c51, rule = BatchedC51.load(cfg.init_checkpoint).config, f"of {cfg.init_checkpoint}"
        else:
            c51, rule = c51_config(cfg, x_b, env.grid.resolution)
        m = cfg.mission
        feats = CellFeatures(m.alpha, m.delta, m.v0) if c51.cell_features else None
        s = cls(cfg, RunFiles.in_folder(cfg.out), TeamRows(env, feats, cfg.reward_norm), eval_env,
                c51, rule, seeds, t_start, eval_scenarios)
        s._log(log)
        return s

    @property
    def dims(self) -> tuple[int, int, int]:
        """(n_agents, obs_dim, n_actions) of the learners."""
        return self.team.obs.shape[0], self.team.obs.shape[1], self.team.mask.shape[1]

    def _log(self, log: Callable[[str], None]) -> None:
        cfg, m, c = self.cfg, self.cfg.mission, self.c51
        log(f"[train] preset {cfg.preset}: mission n_drones={m.n_drones} budgets={m.budgets} m "
            f"alpha={m.alpha} delta={m.delta} /m bias={m.bias} K={m.K} v0={m.v0} scheme={m.scheme} "
            f"sensor_noise={m.sensor_noise} seed={m.seed} grid {m.grid.describe()}; "
            f"MAE(x_b)={self.eval_env.assimilation.mae_background:.4f} ppm")
        log(f"[train] C51 lr={c.lr:g} batch={c.batch_size} buffer={c.buffer_capacity} "
            f"gamma={c.gamma} target_update={c.target_update_period} atoms={c.n_atoms} "
            f"support=[{c.v_min:.4g}, {c.v_max:.4g}] ({self.support_rule}) "
            f"epsilon={c.epsilon_start:g}->{c.epsilon_end:g}/{c.epsilon_decay_steps} "
            f"learning_starts={c.learning_starts} train_every={c.train_every} hidden={c.hidden}")
        log(f"[train] steps={cfg.total_steps} eval every {cfg.eval_every} on seeds "
            f"{self.eval_seeds[0]}..{self.eval_seeds[-1]}, checkpoint every {cfg.checkpoint_every} "
            f"(replay {'saved' if cfg.save_replay else 'not saved'}), device={cfg.device} "
            f"threads={cfg.threads} seed={cfg.seed} out={cfg.out}")


# ============================================================================ trainer
class Trainer:
    """One session of a training run, CleanRL style:

        t = Trainer.fresh(cfg)           # or Trainer.resume(cfg)
        t.run()                          # while t.steps < total: t.step(), then on schedule
                                         # t.evaluate() and t.save()
    """

    def __init__(self, setup: Setup, learner: Learner, state: LoopState,
                 log: Callable[[str], None] = _print):
        self.setup, self.cfg, self.files = setup, setup.cfg, setup.files
        self.learner, self.state, self.log = learner, state, log
        self.start_step = learner.steps
        learner.net.metadata = {"trainer": "smog_planner.train",
                                "mission": dataclasses.asdict(self.cfg.mission),
                                "support_rule": setup.support_rule, "eval_seeds": setup.eval_seeds}
        self.baselines = self._baselines()
        self._rate = (time.perf_counter(), learner.steps)  # steps/s since the previous row

    @classmethod
    def fresh(cls, cfg: TrainConfig, overwrite: bool = False,
              log: Callable[[str], None] = _print) -> Trainer:
        """A new run in cfg.out, with the untrained policy's evaluation as its first row.
        Refuses a folder that holds a run (trainer state or checkpoint) unless overwrite,
        which first deletes that run's files."""
        files = RunFiles.in_folder(cfg.out)
        if not overwrite and any(os.path.exists(p) for p in (files.state, files.checkpoint)):
            raise FileExistsError(f"{cfg.out} already holds a training run: resume it, pick "
                                  f"another out folder, or overwrite it")
        for p in dataclasses.astuple(files):
            if os.path.exists(p):
                os.remove(p)
        s = Setup.build(cfg, log)
        (n, d, a), c51 = s.dims, s.c51
        if cfg.init_checkpoint:
            learner = Learner.from_checkpoint(cfg.init_checkpoint, cfg.seed, range(n), d, a,
                                              cfg.device)
        else:
            learner = Learner.create(d, a, c51, cfg.seed, range(n), device=cfg.device)
        episode_rng = np.random.default_rng(cfg.mission.seed)  # the assimilator's stream
        state = LoopState(0, 0.0, TrainingEpisode.start(episode_rng, s.team.env.grid.n, n),
                          RowAccumulator(), episode_rng)
        s.team.reset(state.episode.start_cells, 0)
        write_atomic(files.metrics, ",".join(METRIC_COLUMNS) + "\n")
        trainer = cls(s, learner, state, log)
        trainer.evaluate()
        return trainer

    @classmethod
    def resume(cls, cfg: TrainConfig, log: Callable[[str], None] = _print) -> Trainer:
        """Continue the run checkpointed in cfg.out where it stopped (train_state.py's
        module doc); CheckpointError if the checkpoint set is missing, bad or of
        another run definition."""
        s = Setup.build(cfg, log)
        st, state = load_state(s.files.state, cfg)
        step = st["step"]
        net = load_net(s.files, cfg, s.c51, s.dims, step)
        replay = load_replay(s.files, cfg, s.c51, s.dims, st.get("replay_added", step),
                             st["replay_saved"], log)
        learner = Learner(net, replay, [agent_streams(cfg.seed, i)[0] for i in net.agents])
        learner.restore_rngs(st["explore_rngs"], s.files.state)  # where the run left them
        # the episode in flight: same env episode, start cells and actions
        s.team.reset(state.episode.start_cells, state.episodes)
        for actions in state.episode.actions:
            s.team.step(np.asarray(actions, np.int64))
        if fingerprint(s.team.obs, s.team.mask) != st["fingerprint"]:
            raise CheckpointError(f"{cfg.out}: the episode in flight does not replay to the saved "
                                  f"observations (env or scenario changed since the checkpoint?)")
        truncate_metrics(s.files.metrics, step, cfg.eval_every)
        log(f"[train] resumed at step {step} (episode {state.episodes}, "
            f"{state.wall_before / 60:.1f} min so far)")
        return cls(s, learner, state, log)

    @property
    def steps(self) -> int:
        """Env steps done (all sessions)."""
        return self.learner.steps

    def wall_time(self) -> float:
        """Training wall time so far, all sessions (s)."""
        return self.state.wall_before + time.perf_counter() - self.setup.t_start

    def step(self) -> Optional[dict[str, Any]]:
        """One joint env step and its transition for the learner (module doc); returns the
        stats of the C51 update it triggered, or None."""
        team, st = self.setup.team, self.state
        obs, mask, live = team.obs.copy(), team.mask.copy(), team.live()
        if team.features is None:
            actions, st.tally.epsilon = self.learner.act(obs, mask, live)  # landed rows: land
        else:  # drones choose in turn, each from the features given its teammates' picks
            st.tally.epsilon = self.learner.epsilon()
            # before any pick they are the slot's features, which team.obs already holds
            encode = lambda p: team.features(team.view, p, (len(p),)) if len(p) else obs  # noqa: E731
            actions, seen = act_in_turn(self.learner.net, encode, mask, st.tally.epsilon,
                                        self.learner.explore_rngs, live)
            obs[live] = seen[live]
        rewards, dones, truncated, info = team.step(actions)
        update = self.learner.observe(obs, actions, rewards, team.obs, team.mask, dones, truncated)
        if update is not None:
            st.tally.add_update(update)
        st.episode.actions.append(actions.tolist())
        for i in np.flatnonzero(live):
            st.episode.returns[i] += float(rewards[i])
        st.episode.team_return += float(info["team_reward"])
        if not team.env.agents:  # every drone landed: next episode, new random start cells
            st.episodes += 1
            st.tally.add_episode(st.episode, float(info["mae_analysis"]))
            st.episode = TrainingEpisode.start(st.episode_rng, team.env.grid.n, len(team.agents))
            team.reset(st.episode.start_cells, st.episodes)
        return update

    def evaluate(self, final: bool = False) -> dict[str, float]:
        """Evaluate the greedy policy on the eval episodes; append and log the metrics row.
        A final (end-of-run) row keeps the tally, so that the checkpoint written after it
        holds what a resumed run, which drops that row, must continue from."""
        e = evaluate(self.setup.eval_env, LearnedPolicy(self.learner.net, epsilon=0.0),
                     self.setup.eval_seeds, self.setup.eval_scenarios)  # the module's
        row = {"step": self.steps, "episodes": self.state.episodes,
               "train_steps": self.learner.net.train_step, **self.state.tally.row(),
               **{k: e[k] for k in METRIC_COLUMNS if k in e}, "wall_time_s": self.wall_time()}
        with open(self.files.metrics, "a") as f:
            f.write(",".join(_fmt(row[k]) for k in METRIC_COLUMNS) + "\n")
        self._log_row(row)
        if not final:
            self.state.tally = RowAccumulator()
        return row

    def save(self) -> None:
        """Write the checkpoint set: the replay buffer (with save_replay), the networks, then
        the trainer state, which names the step and so completes the set."""
        net, st = self.learner.net, self.state
        net.metadata["step"] = self.steps
        if self.cfg.save_replay:
            self.learner.replay.save(self.files.replay)
        net.save(self.files.checkpoint)
        write_state(self.files.state, self.cfg, st, self.learner, self.wall_time(),
                    fingerprint(self.setup.team.obs, self.setup.team.mask))

    def run(self, should_stop: Optional[Callable[[], bool]] = None) -> dict[str, Any]:
        """Train up to cfg.total_steps, evaluating every eval_every and checkpointing every
        checkpoint_every steps; should_stop is polled before each step and ends the session
        early when it returns True.  Ends with a last row and checkpoint (unless just
        written) and the plot; returns the summary (see `train`)."""
        cfg, stopped, saved_at = self.cfg, False, None
        while self.steps < cfg.total_steps:
            if should_stop is not None and should_stop():
                stopped = True
                break
            self.step()
            if self.steps % cfg.eval_every == 0:
                self.evaluate()
            if self.steps % cfg.checkpoint_every == 0:
                self.save()
                saved_at = self.steps
        if self.steps % cfg.eval_every != 0:
            self.evaluate(final=True)
        if saved_at != self.steps:
            self.save()
        plot_curves(self.files.metrics, self.files.png)
        return self._summary(stopped)

    def _baselines(self) -> Optional[dict[str, Any]]:
        """Baseline policies on the eval episodes, measured once per run (baselines.json)."""
        if not self.cfg.baselines:
            return None
        if os.path.exists(self.files.baselines):
            with open(self.files.baselines) as f:
                baselines = json.load(f)
        else:
            baselines = team_baselines(self.cfg, self.setup.eval_env, self.setup.eval_seeds,
                                   self.setup.eval_scenarios)
            write_atomic(self.files.baselines, json.dumps(baselines, indent=1))
        self.log("[train] baselines on the eval episodes: " + ", ".join(
            f"{k} {v['mae_mean']:.4f}" for k, v in baselines.items() if isinstance(v, dict)))
        return baselines

    def _log_row(self, row: dict[str, float]) -> None:
        now, step = time.perf_counter(), row["step"]
        t0, s0 = self._rate
        sps = (step - s0) / max(now - t0, 1e-9)
        eta = (self.cfg.total_steps - step) / sps if sps > 0 and step > s0 else float("nan")
        self._rate = (now, step)
        self.log(f"[train] step {step:>7d}/{self.cfg.total_steps}  ep {row['episodes']:>5d}  "
                 f"eps {row['epsilon']:.2f}  loss {row['loss']:.4f}  ret/agent "
                 f"{row['mean_return']:.3f}  train MAE {row['train_mae']:.3f}  eval MAE "
                 f"{row['eval_mae_mean']:.4f} +- {row['eval_mae_std']:.4f} (x_b "
                 f"{row['eval_mae_background']:.3f})  {row['wall_time_s'] / 60:.1f} min  "
                 f"{sps:.0f} steps/s" + ("" if math.isnan(eta) else f"  ETA {eta / 60:.1f} min"))

    def _summary(self, stopped: bool) -> dict[str, Any]:
        rows = read_metrics(self.files.metrics)
        last = rows[-1] if rows else {}
        best = min(rows, key=lambda r: r["eval_mae_mean"]) if rows else {}
        nan = float("nan")
        summary = {"step": self.steps, "start_step": self.start_step,
                   "episodes": self.state.episodes, "stopped": stopped,
                   "train_steps": self.learner.net.train_step, "wall_time_s": self.wall_time(),
                   "final_eval_mae": last.get("eval_mae_mean", nan),
                   "final_eval_mae_std": last.get("eval_mae_std", nan),
                   "best_eval_mae": best.get("eval_mae_mean", nan),
                   "best_step": int(best.get("step", -1)),
                   "mae_background": last.get("eval_mae_background", nan),
                   **dataclasses.asdict(self.files)}
        base = "" if not self.baselines else "; " + ", ".join(
            f"{k} {v['mae_mean']:.3f}" for k, v in self.baselines.items() if isinstance(v, dict))
        s = summary
        self.log(f"[train] {'stopped' if stopped else 'done'}: {s['step']} steps "
                 f"({s['step'] - s['start_step']} this run), {s['episodes']} episodes, "
                 f"{s['train_steps']} updates, {s['wall_time_s'] / 60:.1f} min; eval MAE "
                 f"{s['final_eval_mae']:.4f} +- {s['final_eval_mae_std']:.4f} ppm (best "
                 f"{s['best_eval_mae']:.4f} at step {s['best_step']}; x_b "
                 f"{s['mae_background']:.3f}{base}); checkpoint {s['checkpoint']}")
        return summary


def train(cfg: TrainConfig, resume: bool = False, overwrite: bool = False,
          should_stop: Optional[Callable[[], bool]] = None,
          log: Callable[[str], None] = _print) -> dict[str, Any]:
    """Train (or, with resume, continue training) the independent C51 learners: one
    `Trainer` session (`Trainer.fresh` or `Trainer.resume`, then `run`).

    should_stop: polled once per step; when it returns True a checkpoint is written and
    training stops early (the CLI wires SIGINT/SIGTERM to it).
    Returns a summary dict: step, start_step, episodes, stopped, train_steps, wall_time_s,
    final/best eval MAE, best_step, mae_background, and the paths of the files (RunFiles).
    """
    trainer = Trainer.resume(cfg, log) if resume else Trainer.fresh(cfg, overwrite, log)
    return trainer.run(should_stop)


if __name__ == "__main__":  # python -m smog_planner.learning.train
    from .train_cli import main
    sys.exit(main())
