"""policy: one drone's planner on the slot protocol (thin node over policies.py; mode train:
turns.py and learner_factory.py).

Subscribes /smog/global_state (and /smog/background for the greedy_variance policies);
answers each state (episode e, step t) in which its drone is active with <ns>/waypoint
(e, t + 1), and sends it again every resend_s until a newer state is accepted. Every policy
computes the team's joint action deterministically from the shared state and keeps its own
entry, so independent nodes agree (e.g. random navigation never sends two drones to one cell).
States and maps pass smog_common/state_gate.py first, taken serialized: one too big for the grid is
refused before it is read.

mode train: the drone's own C51 learner learns online (online.py) from the states, its entry
of /smog/rewards and /smog/episode_start (evaluation episodes are flown greedily); publishes
<ns>/learner (LearnerStatus) after each slot. A cell-feature learner (preset cells) chooses
in turn, as in the offline trainer (features.act_in_turn): drone j answers a state once the
waypoints of the active drones before it in the fleet have come (/drone_k/waypoint), and
chooses from the features given their picks.
"""
import math
import time

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node

from smog_common import qos, topics
from smog_common.convert import drone_id_from_namespace, map_grid, map_values
from smog_common.diagnostics import Refusals, diagnostics_msg
from smog_common.params import declare
from smog_common.resend import Resender
from smog_common.secure import Security
from smog_common.spin import run
from smog_common.state_form import StateIn
from smog_common.state_gate import StateGate
from smog_msgs.msg import (
    EpisodeStart,
    GlobalState,
    LearnerStatus,
    PollutionMap,
    RewardSplit,
    Waypoint,
)

from .params import PolicyParams
from .planners.policies import make_policy
from .planners.team_view import view_from_state
from .turns import TurnTaking

REFUSED = ('duplicate', 'conflict', 'stale', 'future', 'invalid', 'implausible', 'oversize')


class PolicyNode(Node):
    def __init__(self, policies=make_policy, **options):
        # policies: the policy factory (a fleet process shares one, shared.SharedPolicies);
        # options: rclpy Node's (a fleet process names each node's namespace and arguments).
        super().__init__('policy', **options)
        p = declare(self, PolicyParams)
        self.drone_id = drone_id_from_namespace(self.get_namespace(), p.drone_id)
        self.mode, self.params = p.mode, p
        self.training = self.mode == 'train'
        # Online training builds its learner at the first state with the background (it
        # needs the fleet's size and x_b for the atoms' support).
        self.policy = None if self.training else policies(self.mode, **p.policy_kwargs())
        if self.policy is not None:   # a checkpoint for another grid is refused at start
            p.fit(self.policy)
        self.turns = None
        self.gate = StateGate(self.drone_id, p.max_cells)
        # The newest accepted state and its observed cells, while the background that
        # greedy_variance needs has not come.
        self.waiting = None
        self.refusals = Refusals(self.get_logger(), REFUSED)
        self.security = Security(self, p.security, p.keystore, self.refusals)
        self.pub = self.security.publisher(Waypoint, topics.WAYPOINT, qos.EVENTS)
        self.resend = Resender(p.resend_s, self.pub.publish)
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', qos.STATUS)
        self.create_timer(1.0, self.publish_diagnostics)
        if p.resend_s > 0:  # 4 ticks a period: a re-send is at most a quarter period late
            self.create_timer(p.resend_s / 4, lambda: self.resend.tick(time.monotonic()))
        # Serialized (raw): the size is checked before anything is allocated for the content.
        qos.subscribe(self, GlobalState, topics.GLOBAL_STATE, self.on_state, qos.EVENTS,
                      raw=True)
        qos.subscribe(self, PollutionMap, topics.BACKGROUND, self.on_background, qos.LATEST_IN,
                      raw=True)
        if self.training:
            # torch, its optimisers (torch._dynamo, on first use) and TensorBoard take seconds
            # to load: now, while the fleet gathers, not in the first slot.
            import torch
            import torch.utils.tensorboard  # noqa: F401
            torch.optim.Adam([torch.zeros(1, requires_grad=True)])
            self.turns = TurnTaking(self.drone_id, self.make_learner, self.fly,
                                    self.publish_status, self.get_logger().warn)
            qos.subscribe(self, RewardSplit, *self.security.guard(
                topics.REWARDS, 'reward split', self.on_rewards), qos.EVENTS)
            qos.subscribe(self, EpisodeStart, *self.security.guard(
                topics.EPISODE_START, 'episode start', self.on_start), qos.LATEST_IN)
            self.status_pub = self.create_publisher(LearnerStatus, topics.LEARNER, qos.STATUS)
        self.get_logger().info(f'{self.drone_id}: policy {self.mode}')

    @property
    def x_b(self):
        return self.gate.background

    def _read(self, raw: bytes, kind, topic: str, maps: int, what: str, handle):
        """handle(the message of `raw` bytes from `topic`) (maps: how many maps it carries),
        unless it is refused: too big, not such a message, or not proven to come from its
        sender."""
        msg = qos.decode_within(raw, kind, self.gate.max_bytes(maps), self.refusals, what,
                                f'{maps} map(s) of {self.gate.max_cells_now} cells')
        if msg is not None:
            self.security.take(topic, msg, what, handle)

    def on_background(self, raw: bytes):
        self._read(raw, PollutionMap, topics.BACKGROUND, 1, 'background map',
                   self.take_background)

    def take_background(self, msg: PollutionMap):
        try:
            grid, values = map_grid(msg), map_values(msg, self.gate.max_cells_now)
        except ValueError as e:
            return self.refusals.refuse('invalid', 'background map', str(e))
        v = self.gate.judge_background(grid, values)
        if not v.accepted:
            return self.refusals.refuse(v.kind, 'background map', v.reason)
        self.gate.admit_background(grid, values)
        if self.waiting is not None:
            s, observed = self.waiting
            self.waiting = None
            self.answer(s, observed)
        if self.training:
            self.advance()

    def on_state(self, raw: bytes):
        self._read(raw, GlobalState, topics.GLOBAL_STATE, 2, 'global state', self.take_state)

    def take_state(self, m: GlobalState):
        try:
            s = StateIn.from_msg(m, self.gate.max_cells_now)
        except ValueError as e:
            return self.refusals.refuse('invalid', 'global state',
                                        f'episode {m.episode} step {m.step}: {e}')
        v = self.gate.judge(s)
        if not v.accepted:
            self.refusals.refuse(v.kind, 'global state', v.reason)
            if v.kind == 'duplicate':  # the state again: our waypoint may have been lost
                self.resend.repeat((s.episode, s.step + 1), time.monotonic())
            return
        observed = self.gate.admit(s)
        self.resend.drop()
        if self.training:
            self.turns.pairing.state(s.episode, s.step, (s, observed))
            return self.advance()
        if self.policy.needs_background and self.x_b is None:
            self.waiting = (s, observed)
            return
        self.answer(s, observed)

    def view(self, s: StateIn, observed):
        return view_from_state(s.grid, s.episode, s.step, s.cells, s.budgets, s.active, s.x_a,
                               s.variance, x_b=self.x_b, observed_cells=observed)

    def answer(self, s: StateIn, observed):
        i = s.drone_ids.index(self.drone_id)
        if s.done or not s.active[i]:
            return
        try:
            a = int(self.policy.joint_actions(self.view(s, observed))[i])
        except ValueError as e:  # a good state this policy cannot plan (its grid, its fleet)
            return self.refusals.refuse('unanswerable', 'global state',
                                        f'episode {s.episode} step {s.step}: {e}')
        self.fly(s, a)

    def fly(self, s: StateIn, a: int):
        land = a == s.grid.n
        w = Waypoint(drone_id=self.drone_id, episode=s.episode, step=s.step + 1,
                     cell=0 if land else a, land=land)
        w.header.stamp, w.header.frame_id = self.get_clock().now().to_msg(), 'map'
        # Stamped once: a re-send is the same message, a duplicate to the drone.
        self.resend.send((w.episode, w.step), w, time.monotonic())

    # ------------------------------------------------------------ online training
    def on_rewards(self, m: RewardSplit):
        what, key = 'reward split', (m.episode, m.step)
        if len(m.rewards) != len(m.drone_ids) or self.drone_id not in m.drone_ids:
            return self.refusals.refuse('invalid', what, f'{len(m.rewards)} rewards for '
                                        f'{list(m.drone_ids)} (it must pay {self.drone_id})')
        if m.scheme != self.params.scheme:
            return self.refusals.refuse('invalid', what, f'scheme {m.scheme!r}, the mission '
                                        f'splits by {self.params.scheme!r}')
        # A slot's reward comes just before its state: the next step, or step 1 of the next
        # episode.
        last = self.gate.key
        if last is not None and key > (last[0], last[1] + 1) and key != (last[0] + 1, 1):
            return self.refusals.refuse('future', what, f'episode {m.episode} step {m.step}: '
                                        f'the latest state is {last}')
        r = m.rewards[list(m.drone_ids).index(self.drone_id)]
        if not math.isfinite(r):
            return self.refusals.refuse('invalid', 'reward split', f'episode {m.episode} '
                                        f'step {m.step}: reward {r!r}')
        self.turns.pairing.reward(m.episode, m.step, r)
        self.advance()

    def on_start(self, m: EpisodeStart):
        self.turns.pairing.start(m.episode, m.evaluation)
        self.advance()

    def advance(self):
        for e, t in self.turns.advance(self.x_b):
            self.refusals.refuse('unlearnable', 'global state',
                                 f'episode {e} step {t}: its reward split never came')

    def on_pick(self, m: Waypoint, drone: str):
        if m.drone_id != drone:
            return self.refusals.refuse('invalid', 'teammate waypoint',
                                        f'{m.drone_id!r} on /{drone}/{topics.WAYPOINT}')
        self.turns.pick(m.episode, m.step, drone, self.gate.grid.n if m.land else int(m.cell))
        self.advance()

    def make_learner(self, grid, n_drones: int, i: int, drone_ids):
        from .learning.checkpoint import CheckpointError
        from .learning.learner_factory import LearnerPlan
        plan, log = LearnerPlan.of(self.params, self.x_b, grid, n_drones), self.get_logger()
        if plan.features is not None:  # it chooses in turn, after the drones before it
            for k in drone_ids[:i]:
                qos.subscribe(self, Waypoint, *self.security.guard(
                    f'/{k}/{topics.WAYPOINT}', 'teammate waypoint',
                    lambda msg, k=k: self.on_pick(msg, k)), qos.EVENTS)
        try:  # a checkpoint for another mission is no state's fault: the node cannot train
            return plan.build(self.drone_id, i, log.info, log.warn)
        except CheckpointError as e:
            log.fatal(f'{self.drone_id}: cannot train: {e}')
            raise SystemExit(1) from None

    def publish_status(self, e: int, t: int):
        o = self.turns.learner.online
        m = LearnerStatus(drone_id=self.drone_id, episode=e, step=t,
                          env_step=o.learner.steps, train_step=o.learner.net.train_step,
                          epsilon=float(o.epsilon), loss=o.last_loss,
                          last_return=float(o.last_return), checkpoint=o.checkpoint)
        m.header.stamp = self.get_clock().now().to_msg()
        self.status_pub.publish(m)

    def close(self):
        """Teardown of its own, before the process ends (smog_common/spin.py)."""
        if self.turns is not None and self.turns.learner is not None:
            self.turns.learner.close()

    def publish_diagnostics(self):
        self.diag_pub.publish(diagnostics_msg(f'policy {self.drone_id}',
                                              dict(self.refusals.counts, resent=self.resend.resent,
                                                   signed=self.security.signed),
                                              self.get_clock().now().to_msg()))


def main(args=None):
    run(PolicyNode, args)


if __name__ == '__main__':
    main()
