"""mavlink_bridge: one ArduPilot vehicle as drone /drone_<i> (thin node over bridge.BridgeDrone
and mavlink_vehicle.MavlinkVehicle).

The same topics as the simulated `drone` node, so the rest of the graph cannot tell them apart:
subscribes /smog/episode_start and <ns>/waypoint; publishes <ns>/observation once the vehicle
has reached the cell (from its own fresh reported position), again every resend_s until the
next flight (resend.Resender), and <ns>/status (link, mode, armed, battery, position, seconds
since the vehicle's last heartbeat).
"""
import time
from importlib.metadata import entry_points

from rclpy.node import Node

from smog_common.convert import drone_id_from_namespace, observation_msg
from smog_common.diagnostics import Refusals, diagnostics_msg
from smog_common.mission import mission_grid
from smog_common.params import declare
from smog_common.spin import run
from smog_msgs.msg import DroneStatus, EpisodeStart, Waypoint

from . import vehicle_topics
from .bridge import BridgeDrone
from .mavlink_vehicle import MavlinkVehicle, VehicleConfig
from .params import BridgeParams
from .scenario import scenario_from
from .simdrone import Reading, Rejection

LINK = {'ok': DroneStatus.LINK_OK, 'lost': DroneStatus.LINK_LOST,
        'never': DroneStatus.LINK_UNKNOWN}
SENSORS_GROUP = 'smog.sensors'


def sensor_source(name: str, params: BridgeParams):
    """None for the default field sensor, else the plugin's source (see bridge.SensorSource)."""
    if name == 'field':
        return None
    found = {ep.name: ep for ep in entry_points(group=SENSORS_GROUP)}
    if name not in found:
        raise ValueError(f"no sensor source {name!r} (entry-point group '{SENSORS_GROUP}': "
                         f'{sorted(found) or "none installed"})')
    return found[name].load()(params)


class MavlinkBridgeNode(Node):
    def __init__(self):
        super().__init__('mavlink_bridge')
        p = declare(self, BridgeParams)
        self.drone_id = drone_id_from_namespace(self.get_namespace(), p.drone_id)
        scenario = scenario_from(p.scenario, mission_grid(p))
        self.core = BridgeDrone(self.drone_id, scenario.grid, scenario.truth, p.speed_m_s,
                                p.sensor_noise_std, p.seed, sensor_source(p.sensor, p),
                                p.max_sample_age_s)
        self.vehicle = MavlinkVehicle(VehicleConfig(
            url=p.connection, baud=p.baud, map_origin=p.origin(),
            grid_resolution_m=scenario.grid.resolution, altitude_m=p.altitude_m,
            speed_m_s=p.speed_m_s, arrival_radius_m=p.arrival_radius_m,
            heartbeat_timeout_s=p.heartbeat_timeout_s, link_policy=p.on_link_return,
            source_system=p.source_system, signing_key=p.signing_key or None,
            install_signing_key=p.install_signing_key), self.get_logger(), self.drone_id)
        self.refusals = Refusals(self.get_logger(), ('flown', 'illegal', 'link_losses',
                                                     'stale_sample', 'no_position', 'off_map'))
        self.goal = 0  # the vehicle's goal id of the pending order
        self.link, self.recoveries, self.failure = 'never', 0, ''
        vehicle_topics.wire(self, p, self.refusals)
        self.create_timer(0.05, self.poll)
        self.create_timer(p.status_period_s, self.publish_status)
        self.vehicle.start()
        self.get_logger().info(f'{self.drone_id}: vehicle at {p.connection}')

    def on_start(self, msg: EpisodeStart):
        self.execute(self.core.start(msg.episode, msg.drone_ids, msg.start_cells, msg.budgets),
                     f'episode start {msg.episode}', (msg.episode, 0))

    def on_waypoint(self, msg: Waypoint):
        if msg.drone_id != self.drone_id:
            return self.refusals.refuse('invalid', 'waypoint', f'for {msg.drone_id!r}')
        self.execute(self.core.waypoint(msg.episode, msg.step, msg.cell, msg.land),
                     f'waypoint (episode {msg.episode}, step {msg.step})', (msg.episode, msg.step))

    def execute(self, order, what: str, key):
        if isinstance(order, Rejection):
            self.refusals.refuse(order.kind, what, order.reason)
            # The request of a reading already sent came again: it may have been lost.
            return self.resend.repeat(key, time.monotonic())
        self.resend.drop()
        if order.illegal:
            self.refusals.count('illegal')
            self.get_logger().warn(f'step {order.step}: not a legal move: landing')
        if order.land:
            self.vehicle.land()
            position = self.vehicle.state.position
            self.publish(self.core.landed_reading(order, position), position)
            return
        self.refusals.count('flown')
        self.goal = self.vehicle.goto_cell(self.core.grid, order.cell)

    def poll(self):
        s = self.vehicle.state
        if s.link != self.link:
            since = f'{s.seconds_since_heartbeat:.1f} s since the vehicle\'s heartbeat'
            if s.link == 'lost':  # two call sites: rclpy fixes each one's severity
                self.get_logger().error(f'link lost ({since})')
                self.refusals.count('link_losses')
            else:
                self.get_logger().info(f'link {s.link} ({since})')
            self.link = s.link
        if s.recoveries != self.recoveries:
            self.recoveries = s.recoveries
            self.get_logger().warn(f'link back: {s.recovery}')
            if s.recovery == 'land':
                order = self.core.force_land()
                if order is not None:
                    self.publish(self.core.landed_reading(order, s.position), s.position)
        if s.error and s.error != self.failure:
            self.get_logger().error(f'vehicle: {s.error}')
        self.failure = s.error
        pending = self.core.pending
        if pending is not None and s.arrival is not None and s.arrival.goal == self.goal:
            r = self.core.arrived(s.arrival.position, s.arrival.leg_m,
                                  time.monotonic() - s.arrival.time, s.link == 'ok')
            if isinstance(r, Reading):
                self.publish(r, s.arrival.position)
            else:
                self.refusals.refuse(r.kind, 'arrival', r.reason)
                if self.core.pending is not None:  # for a fresh position where it is
                    self.goal = self.vehicle.goto_cell(self.core.grid, pending.cell)
        self.resend.tick(time.monotonic())

    def publish(self, r: Reading, position):
        """r, sensed at the vehicle's reported `position` (its height is the reading's z)."""
        # Stamped once, when sensed: a re-send is the same message (resend.py).
        m = observation_msg(self.drone_id, r, position[2], self.get_clock().now().to_msg())
        self.resend.send((r.episode, r.step), m, time.monotonic())

    def publish_status(self):
        s = self.vehicle.state
        now = self.get_clock().now().to_msg()
        # A vehicle that cannot fly its orders (arming timed out, a command refused, out of
        # GUIDED) is no drone of the mission: not OK, so the assimilator's silence rule
        # takes over rather than waiting for a reading that will not come.
        link = DroneStatus.LINK_DEGRADED if s.phase == 'failed' else LINK[s.link]
        m = DroneStatus(drone_id=self.drone_id, link_state=link,
                        seconds_since_heartbeat=float(min(s.seconds_since_heartbeat, 1e9)),
                        flight_mode=s.mode, armed=s.armed,
                        battery_voltage=float(s.battery_voltage),
                        battery_remaining=float(s.battery_remaining))
        m.header.stamp, m.header.frame_id = now, 'map'
        m.position.x, m.position.y, m.position.z = (float(v) for v in s.position)
        self.status_pub.publish(m)
        c = dict(self.refusals.counts, resent=self.resend.resent, signed=self.security.signed,
                 phase=s.phase, link=s.link,
                 recovery=s.recovery, link_returns=s.recoveries)
        level = 0 if s.link == 'ok' and not s.error else 2
        self.diag_pub.publish(diagnostics_msg(f'mavlink_bridge {self.drone_id}', c, now,
                                              s.error or s.phase, level))

    def close(self):
        """Teardown of its own, before the process ends (smog_common/spin.py)."""
        self.vehicle.close()


def main(args=None):
    run(MavlinkBridgeNode, args)


if __name__ == '__main__':
    main()
