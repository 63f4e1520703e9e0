"""The vehicle side of the slot protocol's topics, one wiring for the simulated drone and the
MAVLink bridge: what they publish, the re-sender of their readings, and their subscriptions to
the episode start (the assimilator's) and their waypoints (their policy's)."""
from diagnostic_msgs.msg import DiagnosticArray

from smog_common import qos, topics
from smog_common.resend import Resender
from smog_common.speakers import ASSIMILATOR, Speakers, policy
from smog_msgs.msg import DroneStatus, EpisodeStart, Observation, Waypoint


def wire(node, params, refusals):
    """Publishers and guarded subscriptions of a vehicle node (on_start, on_waypoint); sets
    node.obs_pub, node.resend, node.status_pub, node.diag_pub and node.speakers."""
    node.obs_pub = node.create_publisher(Observation, topics.OBSERVATION, qos.EVENTS)
    node.resend = Resender(params.resend_s, node.obs_pub.publish)
    node.status_pub = node.create_publisher(DroneStatus, topics.DRONE_STATUS, qos.STATUS)
    node.diag_pub = node.create_publisher(DiagnosticArray, '/diagnostics', qos.STATUS)
    node.speakers = speakers = Speakers(node, refusals, check=params.check_publishers)
    node.create_subscription(EpisodeStart, *speakers.guard(
        topics.EPISODE_START, 'episode start', node.on_start, ASSIMILATOR), qos.LATEST)
    node.create_subscription(Waypoint, *speakers.guard(
        topics.WAYPOINT, 'waypoint', node.on_waypoint, policy(node.get_namespace())),
        qos.EVENTS)
