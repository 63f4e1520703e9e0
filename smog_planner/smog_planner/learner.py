"""The per-step learning schedule of the independent C51 learners (exploration, storing,
updating), shared by the offline trainer and anything else that produces transitions."""
from __future__ import annotations

from typing import Any, Optional

import numpy as np

from .c51 import BatchedC51
from .replay import MultiAgentReplayBuffer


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
    """

    def __init__(self, net: BatchedC51, replay: MultiAgentReplayBuffer):
        shapes = ((net.n_agents, net.obs_dim, net.n_actions),
                  (replay.n_agents, replay.obs_dim, replay.n_actions))
        if shapes[0] != shapes[1]:
            raise ValueError(f"networks (n_agents, obs_dim, n_actions) {shapes[0]} do not match "
                             f"the replay buffer's {shapes[1]}")
        self.net, self.replay = net, replay

    @property
    def steps(self) -> int:
        """Transitions observed so far (all sessions)."""
        return self.net.env_step

    def epsilon(self) -> float:
        """Exploration rate of the next step."""
        cfg = self.net.config
        return 1.0 if self.steps < cfg.learning_starts else cfg.epsilon(self.steps)

    def act(self, obs, masks, rng: np.random.Generator) -> tuple[np.ndarray, float]:
        """Joint epsilon-greedy action (BatchedC51.act) and the epsilon it used."""
        eps = self.epsilon()
        return self.net.act(obs, masks, eps, rng), eps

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
