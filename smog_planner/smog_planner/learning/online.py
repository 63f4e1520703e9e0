"""Online training of one drone's C51 learner from the slot protocol (paper III.C over ROS 2),
without ROS: the policy node's turns (turns.py) hand it each global state (with the drone's
entry of the reward split) and fly the action it returns.

It is the offline trainer's computation for one row (train.py, "Landed drones"): the learner
is `Learner.create(..., agents=[i])`, whose initial weights, exploration and replay sampling
are drone i's own streams, so drone i's learner here evolves as row i of the in-process
trainer's batched learners, given the same episodes. Transitions, from states t and t+1:
  * the drone active in state t: (o_t, a_t, r_{t+1}, o_{t+1}, mask_{t+1}, done = inactive
    in state t+1);
  * the drone inactive in state t (landed or lost): the absorbing row (o_l, land, 0, o_l,
    mask_l, done), o_l and mask_l being the first ones after it went inactive.
Evaluation episodes (EpisodeStart.evaluation) are flown greedily and learned nothing from.

Checkpoints are generations: <folder>/step_<env_step>/ with replay.npz, checkpoint.pt and,
last, learner.json (counters and exploration RNG states): a generation without a readable,
consistent learner.json is incomplete. The two newest are kept; `resume` takes the newest
good one and reports why it skipped any other.
"""
from __future__ import annotations

import json
import math
import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from typing import Optional

import numpy as np

from smog_common.atomic import write_atomic

from .c51 import BatchedC51
from .checkpoint import CheckpointError, check_format
from .learner import Learner
from .replay_buffer import MultiAgentReplayBuffer

STATE_FORMAT = 'smog_planner.online.OnlineLearner'
STATE_VERSION = 1
KEEP = 2


@dataclass
class _Slot:
    """What the learner remembers of the previous state of the episode."""

    step: int
    live: bool
    obs: np.ndarray
    mask: np.ndarray
    action: int


class OnlineLearner:
    """Drone `agent`'s learner (a Learner of one row) fed state by state.

    folder: where its checkpoints go (None: nowhere); checkpoint_every: env steps between
    them (0: only when `save` is called, e.g. before an evaluation block); log: a function
    of one line for reports; scalars: a function (name, value, step) for TensorBoard.
    """

    def __init__(self, learner: Learner, land: int, folder: Optional[str] = None,
                 checkpoint_every: int = 0, log: Callable[[str], None] = print,
                 scalars: Optional[Callable[[str, float, int], None]] = None):
        if learner.net.n_agents != 1:
            raise ValueError(f'an online learner is one drone: got {learner.net.n_agents} rows')
        self.learner, self.land, self.folder = learner, int(land), folder
        self.checkpoint_every, self.log = int(checkpoint_every), log
        self.scalars = scalars or (lambda name, value, step: None)
        self.episode: Optional[int] = None
        self.prev: Optional[_Slot] = None
        self.last: Optional[tuple[np.ndarray, np.ndarray]] = None  # (o_l, mask_l)
        self.episode_return = 0.0
        self.last_return = math.nan
        self.last_loss = math.nan
        self.epsilon = math.nan
        self.checkpoint = ''          # the latest generation written or resumed from
        self.saved_at = learner.steps

    # ---------------------------------------------------------------- slots
    def slot(self, episode: int, step: int, evaluation: bool, obs: np.ndarray,
             mask: np.ndarray, active: bool, reward: Optional[float], done: bool,
             act_obs: Optional[np.ndarray] = None) -> Optional[int]:
        """State `step` of `episode` for this drone (its observation, legal actions, whether it
        is active, its reward for the slot that led here, whether the episode is over);
        returns the action to fly next, or None. act_obs: what it chooses from, when that
        differs from the observation (a cell-feature learner's, given the picks of the drones
        before it: features.act_in_turn); obs stays the previous transition's next one."""
        obs = np.asarray(obs, np.float32)
        act_obs = obs if act_obs is None else np.asarray(act_obs, np.float32)
        mask = np.asarray(mask, bool)
        if episode != self.episode:
            self.episode, self.prev, self.last, self.episode_return = episode, None, None, 0.0
        fly = active and not done
        if evaluation:
            return self._greedy(act_obs, mask) if fly else None
        prev = self.prev
        if prev is not None and step == prev.step + 1:
            if prev.live:
                r = float(reward)
                self.episode_return += r
                self._observe(prev.obs, prev.action, r, obs, mask, not active)
            else:
                o_l, m_l = self.last
                self._observe(o_l, self.land, 0.0, o_l, m_l, True)
        if prev is None or prev.live:
            self.last = (obs, mask)
        action = None
        if fly:
            a, self.epsilon = self.learner.act(act_obs[None], mask[None], np.ones(1, bool))
            action = int(a[0])
        self.prev = _Slot(step, fly, act_obs, mask, self.land if action is None else action)
        if done:
            self.last_return = self.episode_return
            self.scalars('train/return', self.last_return, self.learner.steps)
        return action

    def _greedy(self, obs, mask) -> int:
        q = self.learner.net.q_values(obs[None])[0]
        return int(np.argmax(np.where(mask, q, -np.inf)))

    def _observe(self, obs, action, reward, next_obs, next_mask, done):
        u = self.learner.observe(obs[None], np.array([action]), np.array([reward], np.float32),
                                 next_obs[None], next_mask[None], np.array([done]))
        step = self.learner.steps
        if u is not None:
            self.last_loss = float(u['loss'][0])
            self.scalars('train/loss', self.last_loss, step)
            self.scalars('train/q_taken', float(u['q_taken'][0]), step)
        if step % 100 == 0:
            self.scalars('train/epsilon', self.epsilon, step)
        if self.checkpoint_every and step % self.checkpoint_every == 0:
            self.save()

    # ---------------------------------------------------------------- checkpoints
    def save(self) -> Optional[str]:
        """Write a checkpoint generation (if there is a folder and anything new)."""
        lr = self.learner
        if self.folder is None or (self.checkpoint and self.saved_at == lr.steps):
            return None
        gen = os.path.join(self.folder, f'step_{lr.steps:09d}')
        os.makedirs(gen, exist_ok=True)
        lr.replay.save(os.path.join(gen, 'replay.npz'))
        lr.net.save(os.path.join(gen, 'checkpoint.pt'))
        state = {'format': STATE_FORMAT, 'version': STATE_VERSION, 'env_step': lr.steps,
                 'train_step': lr.net.train_step, 'replay_added': lr.replay.total_added,
                 'explore_rngs': lr.rng_states(), 'last_return': self.last_return}
        write_atomic(os.path.join(gen, 'learner.json'), json.dumps(state))
        self.checkpoint, self.saved_at = gen, lr.steps
        for old in generations(self.folder)[KEEP:]:
            shutil.rmtree(old, ignore_errors=True)
        self.log(f'checkpoint {gen} written')
        return gen


def generations(folder: str) -> list[str]:
    """The checkpoint generations in folder, newest first."""
    if not os.path.isdir(folder):
        return []
    names = sorted((n for n in os.listdir(folder) if n.startswith('step_')), reverse=True)
    return [os.path.join(folder, n) for n in names]


def load_generation(gen: str, expect: Optional[dict] = None) -> tuple[Learner, dict]:
    """The learner saved in one generation, checked for consistency and against `expect`
    (BatchedC51.load's expectations: obs_dim, n_actions, config) and, if given, its
    agents; CheckpointError why not."""
    expect = dict(expect or {})
    agents = expect.pop('agents', None)
    path = os.path.join(gen, 'learner.json')
    try:
        with open(path) as f:
            state = json.load(f)
        check_format(state, path, STATE_FORMAT, STATE_VERSION, 'online learner state')
        net = BatchedC51.load(os.path.join(gen, 'checkpoint.pt'), n_agents=1, **expect)
        replay = MultiAgentReplayBuffer.load(os.path.join(gen, 'replay.npz'))
        if agents is not None and net.agents != tuple(agents):
            raise CheckpointError(f'{gen}: the learner of agent {net.agents}, not {agents}')
        if net.env_step != state['env_step'] or replay.total_added != state['replay_added']:
            raise CheckpointError(f'{gen}: its files are of different steps (networks at '
                                  f'{net.env_step}, replay {replay.total_added} added, state '
                                  f'{state["env_step"]})')
        learner = Learner(net, replay, [np.random.default_rng()])
        learner.restore_rngs(state['explore_rngs'], path)
    except (OSError, ValueError, KeyError, TypeError) as e:
        if isinstance(e, CheckpointError):
            raise
        raise CheckpointError(f'{gen}: unreadable ({type(e).__name__}: {e})') from e
    return learner, state


def team_net(run_dir: str, log: Callable[[str], None] = print) -> BatchedC51:
    """The team's learners of an online run, one N-agent BatchedC51 (for mode greedy):
    row k is the newest good generation of <run_dir>/drone_<k>, for k = 0, 1, ..."""
    import torch
    nets = []
    while os.path.isdir(folder := os.path.join(run_dir, f'drone_{len(nets)}')):
        found = resume(folder, log=log)
        if found is None:
            raise CheckpointError(f'{folder}: no good checkpoint generation')
        nets.append(found[0].net)
    if not nets:
        raise CheckpointError(f'{run_dir}: no drone_<k> folders of an online training run')
    first = nets[0]
    team = BatchedC51(len(nets), first.obs_dim, first.n_actions, first.config,
                      device=first.device, seed=first.seed, dtype=first.dtype,
                      agents=[n.agents[0] for n in nets])
    team.metadata = dict(first.metadata)  # a cell-feature learner's mission (features_for)
    with torch.no_grad():
        for k, net in enumerate(nets):
            if (net.obs_dim, net.n_actions, net.config) != (first.obs_dim, first.n_actions,
                                                            first.config):
                raise CheckpointError(f'{run_dir}: drone_{k} was trained with other settings')
            for dst, src in zip(team.params + team.target_params,
                                net.params + net.target_params):
                dst[k].copy_(src[0])
    team.env_step, team.train_step = first.env_step, first.train_step
    return team


def resume(folder: str, expect: Optional[dict] = None, log: Callable[[str], None] = print,
           set_aside: bool = False) -> Optional[tuple[Learner, dict, str]]:
    """The newest good generation in folder as (learner, state, path), or None if there is
    none (`expect` as load_generation); every generation skipped is logged with its reason.
    set_aside (the folder's own learner only): rename those refused_<name>, so that they
    neither count among the kept ones nor are written into again."""
    for gen in generations(folder):
        try:
            learner, state = load_generation(gen, expect)
        except CheckpointError as e:
            log(f'checkpoint {gen} refused: {e}')
            if set_aside:
                os.replace(gen, os.path.join(folder, 'refused_' + os.path.basename(gen)))
            continue
        return learner, state, gen
    return None
