"""A node's side of the signed protocol (auth.py): its signing publishers and its verified
subscriptions, from the mission keystore (keystore.py).

Every smog node declares `security` (default true) and `keystore` (a path; '' = the
$SMOG_KEYSTORE environment variable). With security on, a node without a usable keystore does
not start: the error names the keystore and what is wrong with it. With it off, the node signs
nothing and takes every message: a WARN at start says so.

A refused message is counted by its kind (`unauthenticated`, `replayed`) and logged once per
source and reason, so a forger on a topic costs one line, never a stall: nothing is refused
because of who else publishes, only because of what a message proves.
"""
from __future__ import annotations

import os

from .auth import Signer, Verifier
from .keystore import KEYSTORE_ENV, KeystoreError, load_private_key, load_trust

SECURITY_DOC = ('sign every protocol message and take only messages that prove their sender '
                '(docs/security.md); false: none is signed or checked')
KEYSTORE_DOC = ("the mission keystore (python -m smog_common.keystore create DIR --drones N); "
                f"'' = ${KEYSTORE_ENV}")
REFUSED = ('unauthenticated', 'replayed')


class Security:
    """node: the rclpy node; refusals: its Refusals (counts and the log line)."""

    def __init__(self, node, security: bool, keystore: str, refusals):
        self.node, self.refusals = node, refusals
        self.refusals.counts.update({k: 0 for k in REFUSED if k not in self.refusals.counts})
        self.identity = node.get_fully_qualified_name()
        self.signer = self.verifier = None
        self._said: set = set()   # the sources (topic, signer, kind, reason) already logged
        if not security:
            node.get_logger().warning(
                'security is off: this node signs nothing and takes any message, so any node '
                'on the network can stall or steer the mission (docs/security.md)')
            return
        root = keystore_root(keystore)
        try:
            trust, key = keys_of(self.identity, root)
        except KeystoreError as e:
            raise KeystoreError(f'security is on but keystore {root!r} is not usable for '
                                f'{self.identity}: {e}') from None
        self.verifier = Verifier(trust)
        if key is not None:
            self.signer = Signer(self.identity, trust.mission, key)

    def name(self, topic: str) -> str:
        """The topic's name in the mission (namespace expanded, no remapping): what a signature
        is for, so that a remapped relay between two nodes passes their messages on intact."""
        return self.node.resolve_topic_name(topic, only_expand=True)

    @property
    def signed(self) -> int:
        return 0 if self.signer is None else self.signer.signed

    def publisher(self, msg_type, topic: str, qos):
        """A publisher whose messages are signed once, when first published (a re-send of the
        same message object is the same message)."""
        pub = self.node.create_publisher(msg_type, topic, qos)
        if self.verifier is None:
            return pub
        if self.signer is None:
            raise KeystoreError(f'{self.identity} has no key in keystore '
                                f'{self.verifier.trust.path}: it may not publish on {topic}')
        return SignedPublisher(pub, self.signer, self.name(topic))

    def guard(self, topic: str, what: str, callback):
        """(topic, a subscription callback that hands on only messages proven for it)."""
        resolved = self.name(topic)
        return topic, lambda msg: self.take(resolved, msg, what, callback)

    def take(self, topic: str, msg, what: str, handle) -> None:
        """handle(msg) if the message proves its sender (admits); a message `handle` refused
        nothing of is taken (Verifier.taken: the signer's newest on the topic)."""
        if not self.admits(topic, msg, what):
            return
        refused = self.refusals.refused
        handle(msg)
        if self.verifier is not None and self.refusals.refused == refused:
            self.verifier.taken(topic, msg)

    def admits(self, topic: str, msg, what: str) -> bool:
        """Whether a message from `topic` (its name in the mission) proves its sender; else
        counted and, the first time for its source and reason, logged. Use take(), which also
        marks it taken."""
        if self.verifier is None:
            return True
        v = self.verifier.judge(topic, msg)
        if v.accepted:
            return True
        # A replay's reason names its sequence numbers: one source per signer, not per message.
        source = (topic, msg.auth.signer, v.kind, v.reason if v.kind != 'replayed' else '')
        if source in self._said:
            self.refusals.count(v.kind)
        else:
            self._said.add(source)
            self.refusals.refuse(v.kind, f'{what} on {topic}', f'{v.reason} (further ones from '
                                 'this source are counted, not logged)')
        return False


def keystore_root(keystore: str) -> str:
    """The keystore a secured node uses: its parameter, else $SMOG_KEYSTORE."""
    root = keystore or os.environ.get(KEYSTORE_ENV, '')
    if not root:
        raise KeystoreError(f'security is on and no keystore is given (parameter keystore, '
                            f'or ${KEYSTORE_ENV}): make one with python -m '
                            'smog_common.keystore create DIR --drones N, or set '
                            'security:=false')
    return root


def keys_of(identity: str, root: str):
    """(trust, private key, or None for a listener) of node `identity` in keystore `root`;
    KeystoreError naming the file and what is wrong with it."""
    trust = load_trust(root)
    speaks = bool(trust.topics.get(identity))
    return trust, load_private_key(root, identity, trust) if speaks else None


class SignedPublisher:
    """An rclpy publisher that signs what it publishes (auth.Signer) for its topic."""

    def __init__(self, pub, signer: Signer, topic: str):
        self.pub, self.signer, self.topic = pub, signer, topic

    def publish(self, msg) -> None:
        if len(msg.auth.signature) == 0:
            self.signer.sign(self.topic, msg)
        self.pub.publish(msg)

    def __getattr__(self, name):   # the rest of rclpy's Publisher, as it is
        return getattr(self.pub, name)


def hand_driven(node, keystore: str) -> Security:
    """The Security of a node a person or a test drives: the keystore identity of its name."""
    from .diagnostics import Refusals
    return Security(node, True, keystore, Refusals(node.get_logger()))
