"""The per-step learning schedule of the independent C51 learners (exploration, storing,
updating), shared by the offline trainer and anything else that produces transitions."""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Optional

import numpy as np

from .c51 import BatchedC51
from .c51_config import C51Config
from .checkpoint import CheckpointError, restore_rng
from .replay_buffer import MultiAgentReplayBuffer


def agent_streams(seed: int, agent: int) -> tuple[np.random.Generator, np.random.Generator]:
    """(explore_rng, replay_rng) of agent `agent` in a run seeded `seed`: its epsilon-greedy
    draws and its replay sampling.  Keyed by the agent alone, so that a drone's learner in
    its own process draws what its row of the team's learner draws."""
    explore, replay = np.random.SeedSequence([seed, 0x5306, agent]).spawn(2)
    return np.random.default_rng(explore), np.random.default_rng(replay)


class Learner:
    """The per-step learning schedule of the independent C51 learners, whatever produces the
    joint transitions (the offline trainer's env loop, or a node building them from messages).

    * act: epsilon-greedy, with epsilon 1 (uniform over the legal actions) for the first
      learning_starts steps, as TF-Agents' tutorial collects its initial steps with a random
      policy; then config.epsilon(steps).
    * observe: store the transition and count the step; every train_every steps, once the
      buffer holds learning_starts transitions, update all agents on one sampled batch (the
      target networks follow inside BatchedC51.update, every target_update_period updates).

    The step count is the networks' env_step, so it is saved and restored with them; the
    warm-up is by steps, the update condition by buffer fill, so a learner resumed with an
    empty buffer explores as before but pauses its updates until the buffer refills.

    Every random stream is per agent (initial weights, exploration, replay sampling; see
    `create`), and the schedule depends only on the step count, so the learner of agents
    [i] fed row i of the team's transitions acts and learns exactly as row i of the learner
    of all agents.
    """

    def __init__(self, net: BatchedC51, replay: MultiAgentReplayBuffer,
                 explore_rngs: Sequence[np.random.Generator]):
        shapes = ((net.n_agents, net.obs_dim, net.n_actions),
                  (replay.n_agents, replay.obs_dim, replay.n_actions))
        if shapes[0] != shapes[1]:
            raise ValueError(f"networks (n_agents, obs_dim, n_actions) {shapes[0]} do not match "
                             f"the replay buffer's {shapes[1]}")
        if len(explore_rngs) != net.n_agents:
            raise ValueError(f"need one explore Generator per agent ({net.n_agents}), "
                             f"got {len(explore_rngs)}")
        self.net, self.replay = net, replay
        self.explore_rngs = list(explore_rngs)

    @classmethod
    def create(cls, obs_dim: int, n_actions: int, config: C51Config, seed: int,
               agents: Sequence[int], device="cpu") -> Learner:
        """A new learner of the agents `agents` (their indices in the team) of a run seeded
        `seed`: networks, replay buffer and exploration all from the agents' own streams
        (`agent_init_seed`, `agent_streams`)."""
        agents = tuple(agents)
        streams = [agent_streams(seed, a) for a in agents]
        net = BatchedC51(len(agents), obs_dim, n_actions, config, device=device, seed=seed,
                         agents=agents)
        replay = MultiAgentReplayBuffer(len(agents), obs_dim, n_actions, config.buffer_capacity,
                                        rngs=[r for _, r in streams])
        return cls(net, replay, [e for e, _ in streams])

    @classmethod
    def from_checkpoint(cls, path: str, seed: int, agents: Sequence[int], obs_dim: int,
                        n_actions: int, device="cpu") -> Learner:
        """The rows `agents` of a trained BatchedC51 checkpoint (weights, optimiser, counters)
        with an empty replay buffer and the agents' streams of a run seeded `seed`: online
        training that starts from a shipped policy (a node: its own row; the trainer: all).
        CheckpointError if its networks are not for this mission's obs_dim and n_actions."""
        agents = tuple(agents)
        net = BatchedC51.load(path, device, obs_dim=obs_dim, n_actions=n_actions,
                              agents=agents)
        streams = [agent_streams(seed, a) for a in agents]
        replay = MultiAgentReplayBuffer(len(agents), net.obs_dim, net.n_actions,
                                        net.config.buffer_capacity, rngs=[r for _, r in streams])
        return cls(net, replay, [e for e, _ in streams])

    @property
    def steps(self) -> int:
        """Transitions observed so far (all sessions)."""
        return self.net.env_step

    def epsilon(self) -> float:
        """Exploration rate of the next step."""
        cfg = self.net.config
        return 1.0 if self.steps < cfg.learning_starts else cfg.epsilon(self.steps)

    def act(self, obs, masks, live=None) -> tuple[np.ndarray, float]:
        """Joint epsilon-greedy action (BatchedC51.act with the agents' own explore
        Generators; rows not live land) and the epsilon it used."""
        eps = self.epsilon()
        return self.net.act(obs, masks, eps, self.explore_rngs, live), eps

    def observe(self, obs, actions, rewards, next_obs, next_masks, done,
                truncated=False) -> Optional[dict[str, Any]]:
        """Take one joint transition (arguments as MultiAgentReplayBuffer.add); returns the
        stats of the update it triggered (BatchedC51.update), or None."""
        cfg = self.net.config
        self.replay.add(obs, actions, rewards, next_obs, next_masks, done, truncated)
        self.net.env_step += 1
        if self.replay.size < cfg.learning_starts or self.steps % cfg.train_every:
            return None
        return self.net.update(self.replay.sample(cfg.batch_size))

    def rng_states(self) -> list[dict]:
        """The explore Generators' states (JSON-able; the replay buffer saves its own)."""
        return [g.bit_generator.state for g in self.explore_rngs]

    def restore_rngs(self, states: list[dict], path: str) -> None:
        """Continue the explore streams from `rng_states()` saved in the checkpoint `path`."""
        if not isinstance(states, list) or len(states) != self.net.n_agents:
            raise CheckpointError(f"{path}: need {self.net.n_agents} explore RNG states, got "
                                  f"{len(states) if isinstance(states, list) else states!r}")
        self.explore_rngs = [restore_rng(s, path) for s in states]
