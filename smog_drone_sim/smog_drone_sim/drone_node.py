"""drone: one simulated drone on the slot protocol (thin node over simdrone.SimDrone).

Subscribes /smog/episode_start and <ns>/waypoint, and /smog/global_state once an episode has
started (a drone behind the assimilator's record takes it up: SimDrone.resume); publishes
<ns>/observation after flying (real time x time_scale; 0 = as fast as possible), again every
resend_s until the next flight (resend.Resender), and <ns>/status as a heartbeat.
"""
import math
import time

from rclpy.node import Node

from smog_common import qos, topics
from smog_common.convert import drone_id_from_namespace, max_message_bytes, observation_msg
from smog_common.diagnostics import Refusals, diagnostics_msg
from smog_common.mission import mission_grid, scenario_of_episode
from smog_common.params import declare
from smog_common.spin import run
from smog_common.state_form import StateIn
from smog_common.state_gate import StateGate
from smog_msgs.msg import DroneStatus, EpisodeStart, GlobalState, Waypoint

from . import vehicle_topics
from .kinematics import flight_position
from .params import DroneParams
from .scenario import scenario_from
from .simdrone import Reading, Rejection, SimDrone

# How long the assimilator's record must stay ahead of the drone before the drone takes it up.
PATIENCE_S = 1.0


class DroneNode(Node):
    def __init__(self, **options):
        # options: rclpy Node's (a fleet process names each node's namespace and arguments)
        super().__init__('drone', **options)
        p = declare(self, DroneParams)
        self.drone_id = drone_id_from_namespace(self.get_namespace(), p.drone_id)
        self.time_scale, self.altitude = p.time_scale, p.altitude_m
        grid = mission_grid(p)
        scenario = scenario_from(p.scenario, grid)
        self.scenarios = {p.scenario: scenario.truth}
        self.switch = (p.scenario, p.next_scenario, p.switch_episode)
        if p.next_scenario:
            changed = scenario_from(p.next_scenario, grid)
            if changed.grid != scenario.grid:
                raise ValueError(f'next_scenario {p.next_scenario!r} is on another grid than '
                                 f'scenario {p.scenario!r}')
            self.scenarios[p.next_scenario] = changed.truth
        self.core = SimDrone(self.drone_id, scenario.grid, scenario.truth, p.speed, p.hover_s,
                             p.sensor_noise_std, p.seed)
        self.refusals = Refusals(self.get_logger(), ('flown', 'illegal', 'resumed'))
        self.flight = None  # (start_xy, target_xy, t0, timer) while in the air
        self.state_sub = None
        self.gate = StateGate(self.drone_id, scenario.grid.n, scenario.grid)
        self.ahead = None   # (since, record) of the newest state ahead of the drone
        vehicle_topics.wire(self, p, self.refusals)
        self.create_timer(PATIENCE_S / 4, self.catch_up)
        self.create_timer(p.status_period_s, self.publish_status)
        if p.resend_s > 0:  # 4 ticks a period: a re-send is at most a quarter period late
            self.create_timer(p.resend_s / 4, lambda: self.resend.tick(time.monotonic()))
        self.get_logger().info(f'{self.drone_id} ready (time_scale {self.time_scale})')

    def on_start(self, msg: EpisodeStart):
        self.core.truth = self.scenarios[scenario_of_episode(msg.episode, *self.switch)]
        out = self.core.start(msg.episode, msg.drone_ids, msg.start_cells, msg.budgets)
        if isinstance(out, Rejection):
            self.refusals.refuse(out.kind, f'episode start {msg.episode}', out.reason)
            self.resend.repeat((msg.episode, 0), time.monotonic())
            return
        self.land_flight()
        self.ahead = None
        self.publish_reading(out)
        # Not before: episode 0 starts once the policies (and viewers) subscribe the state,
        # and a drone must not stand in for one of them. Serialized (raw): the size is
        # checked before anything is allocated.
        if self.state_sub is None:
            self.state_sub = qos.subscribe(self, GlobalState, topics.GLOBAL_STATE,
                                           self.on_state, qos.EVENTS, raw=True)

    def on_state(self, raw: bytes):
        m = qos.decode_within(raw, GlobalState, max_message_bytes(self.core.grid.n, 2),
                              self.refusals, 'global state', "this grid's maps")
        # Only a state ahead of the drone is any use to it: the rest is not even checked.
        if m is not None and self.core.behind(m.episode, m.step):
            self.security.take(topics.GLOBAL_STATE, m, 'global state', self.take_state)

    def take_state(self, m: GlobalState):
        # The policies' check of a state's form (smog_common/state_form.py, through their
        # gate): a malformed state (done while drones fly, a budget below 0, off the
        # grid...) is no record to take up.
        try:
            s = StateIn.from_msg(m, self.core.grid.n)
        except ValueError as e:
            return self.refusals.refuse('invalid', 'global state',
                                        f'episode {m.episode} step {m.step}: {e}')
        v = self.gate.judge_form(s)
        if not v.accepted:
            return self.refusals.refuse(v.kind, 'global state', v.reason)
        i = s.drone_ids.index(self.drone_id)
        record = (s.episode, s.step, int(s.cells[i]), float(s.budgets[i]), not s.active[i])
        self.ahead = (self.ahead[0] if self.ahead else time.monotonic(), record)

    def catch_up(self):
        """Take up the assimilator's record once it has been ahead for PATIENCE_S with no
        waypoint flown: a drone that is merely about to get its waypoint (the state comes a
        moment before it) is not moved, nor by a forged state it gets in that moment."""
        if self.ahead is None or self.flight is not None:
            return
        since, (episode, step, cell, budget, landed) = self.ahead
        if not self.core.behind(episode, step):
            self.ahead = None
            return
        if time.monotonic() - since < PATIENCE_S:
            return
        self.ahead = None
        try:
            self.core.resume(episode, step, cell, budget, landed)
        except ValueError as e:
            return self.refusals.refuse('invalid', f'global state (episode {episode}, step '
                                        f'{step})', str(e))
        self.resend.drop()
        self.refusals.count('resumed')
        how = 'landed (lost or landed in the record)' if landed else 'flying'
        self.get_logger().warn(f'behind the assimilator\'s record (episode {episode}, step '
                               f'{step}) for {PATIENCE_S:g} s: resumed {how} from it at cell '
                               f'{cell} with {budget:.1f} m left')

    def land_flight(self):
        """Forget the flight in progress (a new episode, or arrival) and its timer."""
        if self.flight is not None:
            self.destroy_timer(self.flight[3])
            self.flight = None

    def on_waypoint(self, msg: Waypoint):
        if msg.drone_id != self.drone_id:
            self.refusals.refuse('invalid', 'waypoint', f'for {msg.drone_id!r}')
            return
        start = (self.core.last.x, self.core.last.y) if self.core.last else None
        if self.flight is not None:
            out = self.core.check(msg.episode, msg.step, msg.cell, msg.land) or \
                Rejection('busy', 'still flying the previous waypoint')
        else:
            out = self.core.fly(msg.episode, msg.step, msg.cell, msg.land)
        if isinstance(out, Rejection):
            self.refusals.refuse(out.kind, f'waypoint (episode {msg.episode}, step {msg.step})',
                                 out.reason)
            # The waypoint of the reading held came again: the policy has had no state since,
            # so the reading may be lost.
            self.resend.repeat((msg.episode, msg.step), time.monotonic())
            return
        self.resend.drop()
        self.ahead = None
        if out.illegal:
            self.refusals.count('illegal')
            self.get_logger().warn(f'step {msg.step}: cell {msg.cell} is not a legal move: landing')
        self.refusals.count('flown')
        delay = out.flight_s * self.time_scale
        if delay <= 0:
            self.publish_reading(out)
            return
        timer = self.create_timer(delay, lambda: self.on_arrival(out))
        self.flight = (start, (out.x, out.y), self.get_clock().now().nanoseconds * 1e-9, timer)

    def on_arrival(self, reading: Reading):
        self.land_flight()
        self.publish_reading(reading)

    def publish_reading(self, r: Reading):
        # Stamped once, when sensed: a re-send is the same message (resend.py).
        m = observation_msg(self.drone_id, r, self.altitude, self.get_clock().now().to_msg())
        self.resend.send((r.episode, r.step), m, time.monotonic())

    def publish_status(self):
        now = self.get_clock().now()
        m = DroneStatus(drone_id=self.drone_id, link_state=DroneStatus.LINK_OK,
                        seconds_since_heartbeat=0.0, flight_mode='SIM',
                        battery_voltage=math.nan, battery_remaining=math.nan)
        m.header.stamp, m.header.frame_id = now.to_msg(), 'map'
        last = self.core.last
        m.armed = bool(last is not None and not last.landed)
        if self.flight is not None:
            a, b, t0, _ = self.flight
            elapsed = (now.nanoseconds * 1e-9 - t0) / self.time_scale
            x, y = flight_position(a, b, self.core.speed, elapsed)
        elif last is not None:
            x, y = last.x, last.y
        else:
            x = y = math.nan
        m.position.x, m.position.y, m.position.z = float(x), float(y), self.altitude
        if last is not None and self.core.fleet is not None:
            # A simulated drone's battery is its flight budget (paper eq. 3).
            m.battery_remaining = float(last.budget_remaining / self.core.fleet.b_max[0]) \
                if self.core.fleet.b_max[0] > 0 else 0.0
        self.status_pub.publish(m)
        self.diag_pub.publish(diagnostics_msg(f'drone {self.drone_id}',
                                              dict(self.refusals.counts, resent=self.resend.resent,
                                                   signed=self.security.signed),
                                              now.to_msg()))


def main(args=None):
    run(DroneNode, args)


if __name__ == '__main__':
    main()
