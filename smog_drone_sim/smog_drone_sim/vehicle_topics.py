"""The vehicle side of the slot protocol's topics, one wiring for the simulated drone and the
MAVLink bridge: what they publish (signed), the re-sender of their readings, and their
verified subscriptions to the episode start (the assimilator's) and their waypoints (their
policy's)."""
from diagnostic_msgs.msg import DiagnosticArray

from smog_common import qos, topics
from smog_common.resend import Resender
from smog_common.secure import Security
from smog_msgs.msg import DroneStatus, EpisodeStart, Observation, Waypoint


def wire(node, params, refusals):
    """Publishers and verified subscriptions of a vehicle node (on_start, on_waypoint); sets
    node.obs_pub, node.resend, node.status_pub, node.diag_pub and node.security."""
    node.security = security = Security(node, params.security, params.keystore, refusals)
    node.obs_pub = security.publisher(Observation, topics.OBSERVATION, qos.EVENTS)
    node.resend = Resender(params.resend_s, node.obs_pub.publish)
    node.status_pub = security.publisher(DroneStatus, topics.DRONE_STATUS, qos.STATUS)
    node.diag_pub = node.create_publisher(DiagnosticArray, '/diagnostics', qos.STATUS)
    qos.subscribe(node, EpisodeStart, *security.guard(
        topics.EPISODE_START, 'episode start', node.on_start), qos.LATEST_IN)
    qos.subscribe(node, Waypoint, *security.guard(
        topics.WAYPOINT, 'waypoint', node.on_waypoint), qos.EVENTS)
