"""When one drone's online learner answers a state (policy mode train), without ROS: the
protocol's separate topics put in order (SlotPairing), then each ready state answered in
turn (TurnTaking). A cell-feature learner chooses in turn, as in the offline trainer
(features.act_in_turn): drone i answers a state in which it is active once the waypoints
(t + 1) of the active drones before it in the fleet have come, and chooses from the
features given their picks. The policy node converts the messages and flies the choices.
"""
from __future__ import annotations

from collections.abc import Callable

import numpy as np

from smog_common.state_form import StateIn

from .planners.team_view import view_from_state, view_observations


class SlotPairing:
    """What online training needs of the protocol's separate topics, put in order: a state
    (e, t) is ready once its episode's start has said whether it is an evaluation and, in a
    training episode with t > 0, the drone's reward for slot t is in. Ready states come out
    in (episode, step) order, each with its reward (None where none is needed)."""

    def __init__(self):
        self.pending: dict[tuple[int, int], object] = {}
        self.rewards: dict[tuple[int, int], float] = {}
        self.evaluation: dict[int, bool] = {}
        self.dropped: list[tuple[int, int]] = []  # states whose reward can no longer come

    def start(self, episode: int, evaluation: bool) -> None:
        self.evaluation[episode] = bool(evaluation)

    def reward(self, episode: int, step: int, r: float) -> None:
        self.rewards[(episode, step)] = float(r)

    def state(self, episode: int, step: int, item) -> None:
        self.pending[(episode, step)] = item

    def later_than(self, key: tuple[int, int]) -> bool:
        """Whether a state after `key` is in."""
        return any(k > key for k in self.pending)

    def ready(self):
        """Yield (episode, step, evaluation, reward, item) for every state now ready."""
        while self.pending:
            key = min(self.pending)
            e, t = key
            training = not self.evaluation.get(e, True)
            if t > 0 and training and key not in self.rewards:
                # The assimilator publishes a slot's reward before its state, so a state of a
                # later episode means this reward is lost: learning cannot wait for it.
                if any(k[0] > e for k in self.pending):
                    self.pending.pop(key)
                    self.dropped.append(key)
                    continue
                return
            if e not in self.evaluation:
                return
            item = self.pending.pop(key)
            for old in [k for k in self.rewards if k[0] < e]:
                del self.rewards[old]
            for old in [k for k in self.evaluation if k < e]:
                del self.evaluation[old]
            yield e, t, self.evaluation[e], self.rewards.pop(key, None), item


class TurnTaking:
    """Drone `drone_id`'s turns: the ready states (items (StateIn, observed cells) given to
    `pairing.state`) answered in order by its learner.

    make_learner(grid, n_drones, i, drone_ids): the drone's learner_factory.DroneLearner,
    built at the first turn (its support needs the background, its sizes the fleet's);
    fly(state, action): the waypoint to send; status(episode, step): after every turn;
    warn: a function of one line.
    """

    def __init__(self, drone_id: str, make_learner: Callable, fly: Callable,
                 status: Callable[[int, int], None], warn: Callable[[str], None]):
        self.drone_id = drone_id
        self.make_learner, self.fly, self.status, self.warn = make_learner, fly, status, warn
        self.pairing = SlotPairing()
        self.learner = None
        self.held = None   # a ready state waiting for the picks of the drones before it
        self.picks = {}    # (episode, step, drone) -> the action of its waypoint

    def pick(self, episode: int, step: int, drone: str, action: int) -> None:
        """A teammate's waypoint: the first copy of a key counts (a re-send is the same
        message)."""
        self.picks.setdefault((episode, step, drone), action)

    def advance(self, x_b) -> list[tuple[int, int]]:
        """Answer the held state, then every state now ready, until one waits for picks.
        Returns, newest first, the states dropped once every ready one is answered (their
        reward split never came; the node refuses them)."""
        if self.learner is None and x_b is None:
            return []  # the learner's support needs the background
        if self.held is not None and not self._take(x_b):
            return []
        for item in self.pairing.ready():
            self.held = item
            if not self._take(x_b):
                return []
        dropped, self.pairing.dropped = self.pairing.dropped[::-1], []
        return dropped

    def _take(self, x_b) -> bool:
        """Answer the held state; False while it waits for picks."""
        e, t, evaluation, reward, (s, observed) = self.held
        view = view_from_state(s.grid, s.episode, s.step, s.cells, s.budgets, s.active, s.x_a,
                               s.variance, x_b=x_b, observed_cells=observed)
        i = s.drone_ids.index(self.drone_id)
        if self.learner is None:
            self.learner = self.make_learner(s.grid, view.n_drones, i, s.drone_ids)
        features, act_obs = self.learner.features, None
        if features is None:
            obs = view_observations(view)[i]
        else:
            obs = features(view, rows=(i,))[i]
            if view.active[i] and not s.done:
                picks = self.picks_before(s, i)
                if picks is None:
                    return False
                act_obs = features(view, picks, (i,))[i] if len(picks) else obs
        if reward is not None:
            reward /= self.learner.reward_scale(x_b)
        online = self.learner.online
        a = online.slot(e, t, evaluation, obs, view.action_mask[i], bool(view.active[i]),
                        reward, s.done, act_obs)
        self.held = None
        self.picks = {k: v for k, v in self.picks.items() if k[:2] > (e, t + 1)}
        if a is not None:
            self.fly(s, a)
        if t == 0 and evaluation:
            online.save()  # what an evaluation block evaluates is kept
        self.status(e, t)
        return True

    def picks_before(self, s: StateIn, i: int):
        """The actions of drones 0..i-1 for slot t + 1 (land for those not active), or None
        while one has not come. Once a later state is in, the slot has gone on without a
        missing one (skipped at its deadline): it counts as landing, as the drone did."""
        land, key = s.grid.n, (s.episode, s.step + 1)
        picks = [land if not s.active[k] else self.picks.get((*key, s.drone_ids[k]))
                 for k in range(i)]
        missing = [s.drone_ids[k] for k, a in enumerate(picks) if a is None]
        if not missing:
            return np.array(picks, np.int64)
        if not self.pairing.later_than((s.episode, s.step)):
            return None
        self.warn(f'episode {s.episode} step {s.step}: no waypoint from {missing} before a '
                  'newer state: chose as if they landed')
        return np.array([land if a is None else a for a in picks], np.int64)
