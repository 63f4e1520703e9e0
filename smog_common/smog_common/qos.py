"""QoS of the mission topics (names in topics.py), in one place so that every publisher and
subscriber match.

Everything on the slot protocol is reliable and transient_local: a node that starts late, or
whose discovery has not finished when a message goes out, still gets it (keys make the
replays harmless). Maps and episode starts keep only the newest (depth 1); global states,
observations, waypoints and rewards keep a backlog (EVENTS): a learner must see every state
of an episode, even when the next one follows at once (a landed drone answers nothing), and a
reader that wants only the newest state reads with depth 1.
"""
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

LATEST = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                    reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.TRANSIENT_LOCAL)
EVENTS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50,
                    reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.TRANSIENT_LOCAL)
# A subscription to a latched topic: the publisher keeps only the newest, but the reader keeps
# a backlog, so that a flood of messages it will refuse (a forger's) cannot push the genuine
# one out of its queue before it is read. (Depth is not part of QoS matching.)
LATEST_IN = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
STATUS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                    reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.VOLATILE)
