"""QoS of the mission topics (names in topics.py), in one place so that every publisher and
subscriber match.

Everything on the slot protocol is reliable and transient_local: a node that starts late, or
whose discovery has not finished when a message goes out, still gets it (keys make the
replays harmless). Maps and episode starts keep only the newest (depth 1); global states,
observations, waypoints and rewards keep a backlog (EVENTS): a learner must see every state
of an episode, even when the next one follows at once (a landed drone answers nothing), and a
reader that wants only the newest state reads with depth 1.
"""
import time

from rclpy.duration import Duration
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message


def _reliable(depth: int, durability: DurabilityPolicy) -> QoSProfile:
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE, durability=durability)


LATEST = _reliable(1, DurabilityPolicy.TRANSIENT_LOCAL)
EVENTS = _reliable(50, DurabilityPolicy.TRANSIENT_LOCAL)
# A subscription to a latched topic: the publisher keeps only the newest, but the reader keeps
# a backlog, so that a flood of messages it will refuse (a forger's) cannot push the genuine
# one out of its queue before it is read. (Depth is not part of QoS matching.)
LATEST_IN = _reliable(50, DurabilityPolicy.TRANSIENT_LOCAL)
STATUS = _reliable(10, DurabilityPolicy.VOLATILE)
# An observer (the benchmarks' runner, a test's watcher) must see every message of a
# mission, however busy the machine: reliable, with a deep backlog. OBSERVER also gets what
# latched topics sent before it joined; OBSERVER_VOLATILE is for the volatile ones (statuses,
# /diagnostics, the views' markers), whose publishers a transient_local reader cannot match.
OBSERVER = _reliable(1000, DurabilityPolicy.TRANSIENT_LOCAL)
OBSERVER_VOLATILE = _reliable(1000, DurabilityPolicy.VOLATILE)


def subscribe(node, msg_type, topic: str, callback, profile: QoSProfile, **kwargs):
    """node.create_subscription, saying once at WARN what QoS to publish with when a publisher
    it cannot hear appears (one with ROS's default QoS, volatile, on a latched topic: the
    commonest mismatch; rclpy's own line names the policy but not the cure)."""
    said = []

    def incompatible(event):
        if said:
            return
        said.append(True)
        node.get_logger().warning(
            f'a publisher on {topic} offers QoS this subscription cannot match (its '
            f'{event.last_policy_kind.name.lower()} policy): nothing it sends is heard. '
            f'Publish with reliability {profile.reliability.name.lower()}, durability '
            f'{profile.durability.name.lower()} (smog_common.qos, docs/nodes.md)')
    return node.create_subscription(
        msg_type, topic, callback, profile,
        event_callbacks=SubscriptionEventCallbacks(incompatible_qos=incompatible), **kwargs)


def wait_acked(publishers, timeout_s: float) -> bool:
    """Until every reliable subscriber has acknowledged what `publishers` sent, at most
    `timeout_s` in all: a process that ends at once drops what a slow subscriber (one on a
    loaded machine) has not yet taken, and with it a mission's last state. True when all was
    acknowledged (at once, as a rule)."""
    deadline = time.monotonic() + timeout_s
    acked = True
    for pub in publishers:
        left = max(deadline - time.monotonic(), 0.0)
        acked = pub.wait_for_all_acked(Duration(seconds=left)) and acked
    return acked


_decoded: dict = {}   # message class -> (the bytes, the message) last decoded


def decode(raw: bytes, kind):
    """The message of class `kind` that raw (serialized) bytes hold; RuntimeError if they are
    none. The same bytes again (the nodes of one process each receive every state) give the
    same message object back, decoded once: its readers must not change it."""
    last = _decoded.get(kind)
    if last is None or last[0] != raw:
        last = _decoded[kind] = (raw, deserialize_message(raw, kind))
    return last[1]


def decode_within(raw: bytes, kind, limit: int, refusals, what: str, of: str):
    """decode(raw, kind), or None once refused (refusals.refuse): more than `limit` bytes
    (`of` says what the limit holds), or bytes that are not such a message."""
    if len(raw) > limit:
        return refusals.refuse('oversize', what, f'{len(raw)} bytes, more than the {limit} of '
                               f'{of}')
    try:
        return decode(raw, kind)
    except RuntimeError as e:  # rclpy's RMWError: bytes that are not such a message
        return refusals.refuse('invalid', what, str(e))

