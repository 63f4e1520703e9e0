"""policy: one drone's planner on the slot protocol (thin node over policies.py).

Subscribes /smog/global_state (and /smog/background for the greedy_variance policies);
answers each state (episode e, step t) in which its drone is active with <ns>/waypoint
(e, t + 1). Every policy computes the team's joint action deterministically from the shared
state and keeps its own entry, so independent nodes agree (e.g. random navigation never
sends two drones to one cell).
"""
import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node

from smog_common import qos, topics
from smog_common.convert import drone_id_from_namespace, map_grid, map_values
from smog_common.diagnostics import Refusals, diagnostics_msg
from smog_common.params import declare
from smog_common.spin import run
from smog_msgs.msg import GlobalState, PollutionMap, Waypoint

from .params import PolicyParams
from .policies import make_policy, view_from_state


class PolicyNode(Node):
    def __init__(self):
        super().__init__('policy')
        p = declare(self, PolicyParams)
        self.drone_id = drone_id_from_namespace(self.get_namespace(), p.drone_id)
        self.mode = p.mode
        self.policy = make_policy(self.mode, **p.policy_kwargs())
        self.x_b = None
        self.waiting = None  # a state that arrived before the background greedy_variance needs
        self.episode = -1
        self.observed: dict[int, np.ndarray] = {}
        self.answered = set()
        self.refusals = Refusals(self.get_logger())
        self.pub = self.create_publisher(Waypoint, topics.WAYPOINT, qos.EVENTS)
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', qos.STATUS)
        self.create_timer(1.0, self.publish_diagnostics)
        self.create_subscription(GlobalState, topics.GLOBAL_STATE, self.on_state, qos.LATEST)
        self.create_subscription(PollutionMap, topics.BACKGROUND, self.on_background, qos.LATEST)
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
        if s.done or not active[i]:
            return
        a = int(self.policy.joint_actions(view)[i])
        land = a == grid.n
        w = Waypoint(drone_id=self.drone_id, episode=s.episode, step=s.step + 1,
                     cell=0 if land else a, land=land)
        w.header.stamp, w.header.frame_id = self.get_clock().now().to_msg(), 'map'
        self.pub.publish(w)

    def publish_diagnostics(self):
        self.diag_pub.publish(diagnostics_msg(f'policy {self.drone_id}', self.refusals.counts,
                                              self.get_clock().now().to_msg()))


def main(args=None):
    run(PolicyNode, args)


if __name__ == '__main__':
    main()
