"""policy: one drone's planner on the slot protocol (thin node over policies.py).

Subscribes /smog/global_state (and /smog/background for greedy_variance); answers each state
(episode e, step t) in which its drone is active with <ns>/waypoint (e, t + 1). Every policy
computes the team's joint action deterministically from the shared state and keeps its own
entry, so independent nodes agree (e.g. random navigation never sends two drones to one cell).
"""
import numpy as np
from rclpy.node import Node
from smog_drone_sim import qos
from smog_drone_sim.convert import drone_id_from_namespace, map_grid, map_values
from smog_drone_sim.spin import run
from smog_msgs.msg import GlobalState, PollutionMap, Waypoint

from smog_assimilator.mission import MissionConfig

from .policies import make_policy, view_from_state

# Which node parameters each mode's policy takes.
MODE_PARAMS = {'random': ('seed',), 'lawnmower': ('seed',),
               'greedy_variance': ('alpha', 'delta', 'v0'),
               'greedy': ('checkpoint', 'device', 'epsilon', 'seed')}


class PolicyNode(Node):
    def __init__(self):
        super().__init__('policy')
        d = MissionConfig()
        p = {name: self.declare_parameter(name, default).value for name, default in [
            ('drone_id', ''), ('mode', 'greedy_variance'), ('checkpoint', ''), ('seed', 0),
            ('epsilon', 0.0), ('alpha', d.alpha), ('delta', d.delta), ('v0', d.v0),
            ('device', 'cpu')]}
        self.drone_id = drone_id_from_namespace(self.get_namespace(), p['drone_id'])
        self.mode = p['mode']
        self.policy = make_policy(self.mode, **{k: p[k] for k in MODE_PARAMS.get(self.mode, ())})
        self.x_b = None
        self.waiting = None  # a state that arrived before the background greedy_variance needs
        self.episode = -1
        self.observed: dict[int, np.ndarray] = {}
        self.answered = set()
        self.duplicates = 0
        self.pub = self.create_publisher(Waypoint, qos.WAYPOINT, qos.EVENTS)
        self.create_subscription(GlobalState, qos.GLOBAL_STATE, self.on_state, qos.LATEST)
        self.create_subscription(PollutionMap, qos.BACKGROUND, self.on_background, qos.LATEST)
        self.get_logger().info(f'{self.drone_id}: policy {self.mode}')

    def on_background(self, msg: PollutionMap):
        self.x_b = map_values(msg)
        if self.waiting is not None:
            self.on_state(self.waiting)

    def on_state(self, s: GlobalState):
        if self.mode == 'greedy_variance' and self.x_b is None:
            self.waiting = s
            return
        self.waiting = None
        if s.episode != self.episode:
            self.episode, self.observed, self.answered = s.episode, {}, set()
        grid = map_grid(s.analysis)
        cells = grid.cell_of(np.array([p.x for p in s.positions]),
                             np.array([p.y for p in s.positions]))
        active = np.array(s.active, dtype=bool)
        # Who sensed at step t: the drones still active in state t (landing senses nothing).
        self.observed.setdefault(s.step, cells[active])
        if s.done or (s.episode, s.step) in self.answered:
            self.duplicates += (s.episode, s.step) in self.answered
            return
        if self.drone_id not in s.drone_ids:
            self.get_logger().warn(f'{self.drone_id} is not in the global state {list(s.drone_ids)}')
            return
        i = list(s.drone_ids).index(self.drone_id)
        if not active[i]:
            return
        observed = np.concatenate([self.observed[t] for t in sorted(self.observed)])
        view = view_from_state(grid, s.episode, s.step, cells, np.array(s.budgets), active,
                               map_values(s.analysis), map_values(s.variance), x_b=self.x_b,
                               observed_cells=observed)
        a = int(self.policy.joint_actions(view)[i])
        land = a == grid.n
        w = Waypoint(drone_id=self.drone_id, episode=s.episode, step=s.step + 1,
                     cell=0 if land else a, land=land)
        w.header.stamp, w.header.frame_id = self.get_clock().now().to_msg(), 'map'
        self.pub.publish(w)
        self.answered.add((s.episode, s.step))


def main(args=None):
    run(PolicyNode, args)


if __name__ == '__main__':
    main()
