"""views: the mission in standard messages for RViz and Foxglove (thin node over views.py).

Subscribes, with its publishers' QoS (smog_common.qos; latched topics with a backlog):
/smog/episode_start, /smog/global_state, /smog/analysis, /smog/variance, /smog/background,
/drone_<i>/waypoint, /drone_<i>/observation.
Publishes (conventions, scale and marker namespaces: views.py):
  /smog/view/analysis_grid, /smog/view/variance_grid, /smog/view/background_grid
      nav_msgs/OccupancyGrid; reliable, transient_local, depth 1 (what RViz's Map display and
      Foxglove ask of a map);
  /smog/view/markers
      visualization_msgs/MarkerArray (drones, targets, tracks, the grids' legends); reliable,
      volatile, depth 10.
Frames: everything is in 'map' (ENU, REP 103/105), the frame of the smog messages. No TF is
published (tf2_msgs is not among the installed packages): a viewer with 'map' as its fixed
or display frame draws the views as they are (tf2 needs no transform from a frame to itself).
A view is converted and published only while it has a subscriber, and a new subscriber is sent
the current one at once.
Every message is verified first (smog_common/secure.py): the views show only what the
mission's own nodes sent. Parameters: views.ViewsParams (n_drones, security, keystore).
"""
from nav_msgs.msg import OccupancyGrid
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from visualization_msgs.msg import MarkerArray

from smog_common import qos, topics
from smog_common.convert import map_grid, map_values
from smog_common.diagnostics import Refusals
from smog_common.mission import drone_ids
from smog_common.params import declare
from smog_common.secure import Security
from smog_common.spin import run
from smog_msgs.msg import EpisodeStart, GlobalState, Observation, PollutionMap, Waypoint

from . import views

MAPS = {'analysis': topics.ANALYSIS, 'variance': topics.VARIANCE,
        'background': topics.BACKGROUND}
CLOSE_ACK_S = 2.0
GRID_TOPIC = '/smog/view/{}_grid'
MARKERS_TOPIC = '/smog/view/markers'
MARKERS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)


class View:
    """A publisher whose message is built from the node's latest inputs, only when listened to."""

    def __init__(self, node: Node, msg_type, topic: str, profile, build):
        self.build = build
        self.pub = node.create_publisher(
            msg_type, topic, profile,
            event_callbacks=PublisherEventCallbacks(matched=self._matched))

    def _matched(self, info):
        # Without this a viewer that arrives between inputs would wait for the next slot, or
        # be handed a stale transient_local map, or nothing if no one listened when it came.
        if info.current_count_change > 0:
            self.update()

    def update(self):
        if self.pub.get_subscription_count() == 0:
            return
        msg = self.build()
        if msg is not None:
            self.pub.publish(msg)


class ViewsNode(Node):
    def __init__(self):
        super().__init__('views')
        p = declare(self, views.ViewsParams)
        self.ids = drone_ids(p.n_drones)
        self.scene = views.Scene(self.ids)
        self.refusals = Refusals(self.get_logger())
        self.security = guard = Security(self, p.security, p.keystore, self.refusals)
        self.maps = {}   # name -> the latest PollutionMap
        self.legends = {}  # name -> (the map, its scale marker): made once per map, when watched
        self.grids = {name: View(self, OccupancyGrid, GRID_TOPIC.format(name), qos.LATEST,
                                 lambda name=name: self._grid(name)) for name in MAPS}
        self.markers = View(self, MarkerArray, MARKERS_TOPIC, MARKERS_QOS, self._markers)
        for name, topic in MAPS.items():
            qos.subscribe(self, PollutionMap, *guard.guard(
                topic, f'{name} map', lambda m, name=name: self.on_map(name, m)), qos.LATEST_IN)
        qos.subscribe(self, EpisodeStart, *guard.guard(
            topics.EPISODE_START, 'episode start', self.on_start), qos.LATEST_IN)
        self.state_sub = None
        for d in self.ids:
            qos.subscribe(self, Waypoint, *guard.guard(
                f'/{d}/{topics.WAYPOINT}', 'waypoint', lambda m, d=d: self.on_waypoint(m, d)),
                qos.EVENTS)
            qos.subscribe(self, Observation, *guard.guard(
                f'/{d}/{topics.OBSERVATION}', 'observation',
                lambda m, d=d: self.on_observation(m, d)), qos.EVENTS)

    def close(self):
        # Stopped at a mission's end (spin.py): what the viewers have not yet taken is
        # delivered first, within the launcher's grace before SIGTERM (5 s).
        qos.wait_acked([v.pub for v in (*self.grids.values(), self.markers)], CLOSE_ACK_S)

    def _grid(self, name):
        return views.grid_msg(self.maps[name]) if name in self.maps else None

    def _markers(self):
        for name, m in self.maps.items():
            if self.legends.get(name, (None,))[0] is not m:
                self.legends[name] = (m, views.legend_marker(name, m))
        return views.markers_msg(self.scene, [self.legends[name][1] for name in self.maps])

    def on_map(self, name, msg: PollutionMap):
        try:
            map_grid(msg), map_values(msg)
        except ValueError as e:
            self.refusals.refuse('invalid', f'{name} map', str(e))
            return
        self.maps[name] = msg
        self.grids[name].update()
        self.markers.update()

    def on_start(self, _msg: EpisodeStart):
        # The global state only once an episode has begun: episode 0 starts when n_drones +
        # `viewers` nodes subscribe it, and this node must not stand in for a recorder the
        # mission waits for. Its latest state (transient_local) still comes.
        if self.state_sub is None:
            self.state_sub = qos.subscribe(self, GlobalState, *self.security.guard(
                topics.GLOBAL_STATE, 'global state', self.on_state), qos.LATEST_IN)

    def on_state(self, msg: GlobalState):
        try:
            grid = map_grid(msg.analysis)
        except ValueError as e:
            self.refusals.refuse('invalid', f'global state {msg.step}', str(e))
            return
        if self.scene.update_state(msg.episode, msg.step, msg.header.stamp, msg.drone_ids,
                                   [(p.x, p.y, p.z) for p in msg.positions], msg.active, grid):
            self.markers.update()

    def _from(self, msg, topic_drone: str) -> bool:
        if msg.drone_id != topic_drone:
            self.refusals.refuse('invalid', f'{type(msg).__name__} on /{topic_drone}',
                                 f'it is for {msg.drone_id!r}')
        return msg.drone_id == topic_drone

    def on_waypoint(self, msg: Waypoint, topic_drone: str):
        if self._from(msg, topic_drone) and self.scene.update_waypoint(
                msg.drone_id, msg.episode, msg.step, msg.cell, msg.land):
            self.markers.update()

    def on_observation(self, msg: Observation, topic_drone: str):
        p = msg.position
        if self._from(msg, topic_drone) and self.scene.update_observation(
                msg.drone_id, msg.episode, msg.step, (p.x, p.y, p.z)):
            self.markers.update()


def main(args=None):
    run(ViewsNode, args)


if __name__ == '__main__':
    main()
