"""Who may speak on the mission's topics: the ROS graph's publisher identities.

The wheels' Fast DDS is built without DDS Security (no PKI-DH authentication, no access
control), so SROS2 cannot be used, and Jazzy's rclpy does not say which publisher sent a
message. What the graph does say is which nodes publish on a topic. A protocol topic has its
speakers (the assimilator for /smog/*, drone i's vehicle node for its observations and status,
its policy for its waypoints); while any other node publishes on it -- or did, within
`grace_s`, since a message is handled a little after it arrived -- its messages are refused
as 'intruder', counted and logged once per intruder. The senders re-send (at-least-once), so
the genuine message gets through once the intruder has gone.

What this stops: a stray or forged publisher under another node name (`ros2 topic pub`, a
misconfigured or replaying node) can neither feed the map nor push the protocol around. What
it does not stop: a publisher that takes an authorised node's name; against that only DDS
Security helps, and the content checks of every node (keys, sizes, ranges, plausibility).
"""
from __future__ import annotations

import time

# The speakers, as the mission's launch file names them (a drone's nodes in its namespace).
ASSIMILATOR = '/assimilator'
CHECK_DOC = ('refuse protocol messages while a node other than their speaker publishes on '
             'their topic (smog_common/speakers.py); false for a hand-driven node')


def vehicle(namespace: str) -> str:
    """Drone i's vehicle node: the simulated drone or the MAVLink bridge."""
    return f"{namespace.rstrip('/')}/drone"


def policy(namespace: str) -> str:
    return f"{namespace.rstrip('/')}/policy"


class Speakers:
    def __init__(self, node, refusals, grace_s: float = 1.0, check: bool = True):
        self.node, self.refusals = node, refusals
        self.grace_s, self.check = grace_s, check
        self._allowed: dict[str, frozenset] = {}
        self._seen: dict[str, float] = {}     # topic -> when an intruder was last seen
        self._named: set = set()               # (topic, intruder) already logged
        self._intruded: set = set()            # topics refusing since their last admitted message

    def allow(self, topic: str, *node_names: str) -> str:
        """Only these fully qualified nodes (e.g. '/assimilator', '/drone_0/policy') may
        publish on `topic`; returns the resolved topic name."""
        resolved = self.node.resolve_topic_name(topic)
        self._allowed[resolved] = frozenset(node_names)
        return resolved

    def guard(self, topic: str, what: str, callback, *node_names: str):
        """(resolved topic, a subscription callback that hands on only admitted messages)."""
        resolved = self.allow(topic, *node_names)

        def guarded(msg):
            if self.admits(resolved, what):
                callback(msg)
        return resolved, guarded

    def admits(self, topic: str, what: str) -> bool:
        """Whether a message just taken from `topic` may be used (False: refused, counted)."""
        if not self.check:
            return True
        allowed, now = self._allowed[topic], time.monotonic()
        intruders = sorted({_fqn(p) for p in self.node.get_publishers_info_by_topic(topic)}
                           - allowed)
        for who in intruders:
            self._seen[topic] = now
            if (topic, who) not in self._named:
                self._named.add((topic, who))
                self.node.get_logger().warning(
                    f'{who} publishes on {topic}, where only {sorted(allowed)} may: its '
                    'messages are refused while it is there')
        if now - self._seen.get(topic, -float('inf')) <= self.grace_s:
            # Every refusal is counted; one WARN line per intrusion, not one per re-send.
            if topic in self._intruded:
                self.refusals.count('intruder')
            else:
                self._intruded.add(topic)
                self.refusals.refuse('intruder', what, f'another node publishes on {topic} '
                                     '(its messages are counted, not logged, until it goes)')
            return False
        self._intruded.discard(topic)
        return True


def _fqn(info) -> str:
    return f"{info.node_namespace.rstrip('/')}/{info.node_name}"
