"""policy: one drone's planner on the slot protocol (thin node over policies.py).

Subscribes /smog/global_state (and /smog/background for the greedy_variance policies);
answers each state (episode e, step t) in which its drone is active with <ns>/waypoint
(e, t + 1). Every policy computes the team's joint action deterministically from the shared
state and keeps its own entry, so independent nodes agree (e.g. random navigation never
sends two drones to one cell).

mode train: the drone's own C51 learner learns online (online.py) from the states, its entry
of /smog/rewards and /smog/episode_start (evaluation episodes are flown greedily); publishes
<ns>/learner (LearnerStatus) after each slot.
"""
import dataclasses
import json
import os

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node

from smog_common import qos, topics
from smog_common.convert import drone_id_from_namespace, map_grid, map_values
from smog_common.diagnostics import Refusals, diagnostics_msg
from smog_common.params import declare
from smog_common.spin import run
from smog_msgs.msg import (
    EpisodeStart,
    GlobalState,
    LearnerStatus,
    PollutionMap,
    RewardSplit,
    Waypoint,
)

from .observation import obs_dim
from .params import PolicyParams
from .policies import make_policy, view_from_state, view_observations


class PolicyNode(Node):
    def __init__(self):
        super().__init__('policy')
        p = declare(self, PolicyParams)
        self.drone_id = drone_id_from_namespace(self.get_namespace(), p.drone_id)
        self.mode, self.params = p.mode, p
        self.training = self.mode == 'train'
        # Online training builds its learner at the first state (it needs the fleet's size
        # and the background for the atoms' support).
        self.policy = _NeedsBackground() if self.training else \
            make_policy(self.mode, **p.policy_kwargs())
        self.online = None
        self.pairing = None
        self.x_b = None
        self.waiting = None  # a state that arrived before the background greedy_variance needs
        self.episode = -1
        self.observed: dict[int, np.ndarray] = {}
        self.answered = set()
        self.refusals = Refusals(self.get_logger())
        self.pub = self.create_publisher(Waypoint, topics.WAYPOINT, qos.EVENTS)
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', qos.STATUS)
        self.create_timer(1.0, self.publish_diagnostics)
        self.create_subscription(GlobalState, topics.GLOBAL_STATE, self.on_state, qos.EVENTS)
        self.create_subscription(PollutionMap, topics.BACKGROUND, self.on_background, qos.LATEST)
        if self.training:
            # torch, its optimisers (torch._dynamo, on first use) and TensorBoard take seconds
            # to load: now, while the fleet gathers, not in the first slot.
            import torch
            import torch.utils.tensorboard  # noqa: F401

            from .online import SlotPairing
            torch.optim.Adam([torch.zeros(1, requires_grad=True)])
            self.pairing = SlotPairing()
            self.create_subscription(RewardSplit, topics.REWARDS, self.on_rewards, qos.EVENTS)
            self.create_subscription(EpisodeStart, topics.EPISODE_START, self.on_start,
                                     qos.LATEST)
            self.status_pub = self.create_publisher(LearnerStatus, topics.LEARNER, qos.STATUS)
        self.get_logger().info(f'{self.drone_id}: policy {self.mode}')

    def on_background(self, msg: PollutionMap):
        try:
            self.x_b = map_values(msg)
        except ValueError as e:
            self.refusals.refuse('invalid', 'background map', str(e))
            return
        if self.waiting is not None:
            self.on_state(self.waiting)

    def _refuse(self, kind: str, reason: str):
        self.refusals.refuse(kind, 'global state', reason)

    def on_state(self, s: GlobalState):
        if self.policy.needs_background and self.x_b is None:
            self.waiting = s
            return
        self.waiting = None
        if s.episode < self.episode:
            return self._refuse('stale', f'episode {s.episode}, flying episode {self.episode}')
        if (s.episode, s.step) in self.answered:
            return self._refuse('duplicate', f'episode {s.episode} step {s.step}')
        try:
            self.answer(s)
        except (ValueError, IndexError) as e:  # a malformed state: refuse it, never crash
            self._refuse('invalid', f'episode {s.episode} step {s.step}: {e}')

    def answer(self, s: GlobalState):
        if s.episode != self.episode:
            self.episode, self.observed, self.answered = s.episode, {}, set()
        grid = map_grid(s.analysis)
        cells = grid.cell_of(np.array([p.x for p in s.positions]),
                             np.array([p.y for p in s.positions]))
        active = np.array(s.active, dtype=bool)
        if self.drone_id not in s.drone_ids:
            raise ValueError(f'{self.drone_id} is not in the global state {list(s.drone_ids)}')
        i = list(s.drone_ids).index(self.drone_id)
        view = view_from_state(grid, s.episode, s.step, cells, np.array(s.budgets), active,
                               map_values(s.analysis), map_values(s.variance), x_b=self.x_b,
                               observed_cells=np.concatenate(
                                   [self.observed.get(t, []) for t in sorted(self.observed)]
                                   + [cells[active]]).astype(np.int64))
        # Who sensed at step t: the drones still active in state t (landing senses nothing).
        self.observed.setdefault(s.step, cells[active])
        self.answered.add((s.episode, s.step))
        if self.training:
            return self.queue(s, grid, view, i)
        if s.done or not active[i]:
            return
        self.fly(s, int(self.policy.joint_actions(view)[i]), grid)

    def fly(self, s: GlobalState, a: int, grid):
        land = a == grid.n
        w = Waypoint(drone_id=self.drone_id, episode=s.episode, step=s.step + 1,
                     cell=0 if land else a, land=land)
        w.header.stamp, w.header.frame_id = self.get_clock().now().to_msg(), 'map'
        self.pub.publish(w)

    # ------------------------------------------------------------ online training
    def on_rewards(self, m: RewardSplit):
        if len(m.rewards) != len(m.drone_ids):
            return self.refusals.refuse('invalid', 'reward split', f'{len(m.rewards)} rewards '
                                        f'for {len(m.drone_ids)} drones')
        if self.drone_id in m.drone_ids:
            self.pairing.reward(m.episode, m.step,
                                m.rewards[list(m.drone_ids).index(self.drone_id)])
            self.advance()

    def on_start(self, m: EpisodeStart):
        self.pairing.start(m.episode, m.evaluation)
        self.advance()

    def queue(self, s: GlobalState, grid, view, i: int):
        self.pairing.state(s.episode, s.step, (s, grid, view, i))
        self.advance()

    def advance(self):
        for e, t, evaluation, reward, (s, grid, view, i) in self.pairing.ready():
            if self.online is None:
                self.online = self.make_learner(view, grid, i)
            a = self.online.slot(e, t, evaluation, view_observations(view)[i],
                                 view.action_mask[i], bool(view.active[i]), reward, s.done)
            if a is not None:
                self.fly(s, a, grid)
            if t == 0 and evaluation:
                self.online.save()  # what an evaluation block evaluates is kept
            self.publish_status(e, t)
        while self.pairing.dropped:
            e, t = self.pairing.dropped.pop()
            self._refuse('unlearnable', f'episode {e} step {t}: its reward split never came')

    def make_learner(self, view, grid, i: int):
        import torch

        from .checkpoint import CheckpointError
        from .learner import Learner
        from .online import OnlineLearner, resume
        from .train_config import c51_config, preset
        p, log = self.params, self.get_logger()
        torch.set_num_threads(p.threads)
        n = view.n_drones
        cfg = preset(p.preset, mission=p.mission(n), seed=p.seed)
        c51, rule = c51_config(cfg, self.x_b, grid.resolution)
        if c51.cell_features:
            log.fatal(f"{self.drone_id}: cannot train preset {p.preset!r} over topics: its drones "
                      f"choose in turn (features.act_in_turn), which needs the team's networks "
                      f"in one process; train it with the offline trainer")
            raise SystemExit(1)
        folder = os.path.join(p.run_dir, self.drone_id) if p.run_dir else None
        d, a = obs_dim(grid.n, n), grid.n + 1
        try:  # a checkpoint for another mission is no state's fault: the node cannot train
            found = resume(folder, dict(obs_dim=d, n_actions=a, agents=[i]), log.warn,
                           set_aside=True) if folder else None
            if found is None and p.init_checkpoint:
                learner = Learner.from_checkpoint(p.init_checkpoint, p.seed, [i], d, a,
                                                  p.device)
        except CheckpointError as e:
            log.fatal(f'{self.drone_id}: cannot train: {e}')
            raise SystemExit(1) from None
        if found is not None:
            learner, _, gen = found
            log.info(f'{self.drone_id}: resuming online training from {gen} '
                     f'(step {learner.steps})')
        elif p.init_checkpoint:
            log.info(f'{self.drone_id}: online training from {p.init_checkpoint} (row {i}, '
                     f'step {learner.steps})')
        else:
            learner = Learner.create(d, a, c51, p.seed, [i], device=p.device)
            log.info(f'{self.drone_id}: online training from scratch, preset {p.preset}, '
                     f'support [{c51.v_min:.4g}, {c51.v_max:.4g}] ({rule})')
        scalars = None
        if folder:
            os.makedirs(folder, exist_ok=True)
            with open(os.path.join(folder, 'params.json'), 'w') as f:
                json.dump(dataclasses.asdict(p), f, indent=1)
            from torch.utils.tensorboard import SummaryWriter
            self.writer = SummaryWriter(os.path.join(p.run_dir, 'tb', self.drone_id),
                                        flush_secs=10)
            scalars = self.writer.add_scalar
        else:
            log.warn(f'{self.drone_id}: no run_dir: online training keeps no checkpoint')
        online = OnlineLearner(learner, grid.n, folder, p.checkpoint_every,
                               log=log.info, scalars=scalars)
        if found is not None:
            online.checkpoint, online.last_return = found[2], found[1]['last_return']
        return online

    def publish_status(self, e: int, t: int):
        o = self.online
        m = LearnerStatus(drone_id=self.drone_id, episode=e, step=t,
                          env_step=o.learner.steps, train_step=o.learner.net.train_step,
                          epsilon=float(o.epsilon), loss=o.last_loss,
                          last_return=float(o.last_return), checkpoint=o.checkpoint)
        m.header.stamp = self.get_clock().now().to_msg()
        self.status_pub.publish(m)

    def destroy_node(self):
        if self.online is not None:
            self.online.save()
            if getattr(self, 'writer', None) is not None:
                self.writer.close()
        return super().destroy_node()

    def publish_diagnostics(self):
        self.diag_pub.publish(diagnostics_msg(f'policy {self.drone_id}', self.refusals.counts,
                                              self.get_clock().now().to_msg()))


class _NeedsBackground:
    """Mode train's stand-in policy until its learner exists: wait for the background."""

    needs_background = True


def main(args=None):
    run(PolicyNode, args)


if __name__ == '__main__':
    main()
