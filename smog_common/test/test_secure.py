"""A node's verified subscriptions (secure.py), with a stand-in for the rclpy node."""
import logging

import pytest

from smog_common import keystore as ks
from smog_common.auth import Signer
from smog_common.diagnostics import Refusals
from smog_common.secure import Security
from smog_msgs.msg import Waypoint

TOPIC = '/drone_0/waypoint'


class _Node:
    """What Security asks of an rclpy node."""

    def get_fully_qualified_name(self):
        return '/drone_0/drone'

    def get_logger(self):
        return logging.getLogger('test_secure')

    def resolve_topic_name(self, topic, only_expand=False):
        return topic


@pytest.fixture
def security(tmp_path):
    root = str(tmp_path / 'keys')
    ks.create(root, 1, mission='m')
    node = _Node()
    trust = ks.load_trust(root)
    policy = Signer('/drone_0/policy', trust.mission,
                    ks.load_private_key(root, '/drone_0/policy', trust))
    return Security(node, True, root, Refusals(node.get_logger())), policy


def _waypoint(step, cell):
    return Waypoint(drone_id='drone_0', episode=1, step=step, cell=cell)


def test_a_message_its_handler_refuses_is_not_taken(security):
    """A later-signed message refused for its content (a faulty insider's) leaves the genuine
    earlier-signed one, and its re-sends, to be taken."""
    sec, policy = security
    genuine = policy.sign(TOPIC, _waypoint(2, 33))
    forged = policy.sign(TOPIC, _waypoint(2, 999))
    taken = []

    def handle(w):
        if w.cell >= 100:
            return sec.refusals.refuse('invalid', 'waypoint', 'off the grid')
        taken.append(w.cell)

    for w in (forged, genuine, genuine):
        sec.take(TOPIC, w, 'waypoint', handle)
    assert taken == [33, 33]
    assert sec.refusals.counts['invalid'] == 1 and sec.refusals.counts['replayed'] == 0


def test_a_message_older_than_one_taken_is_a_replay(security):
    sec, policy = security
    old, new = policy.sign(TOPIC, _waypoint(2, 33)), policy.sign(TOPIC, _waypoint(3, 34))
    taken = []
    for w in (new, old):
        sec.take(TOPIC, w, 'waypoint', lambda m: taken.append(m.step))
    assert taken == [3]
    assert sec.refusals.counts['replayed'] == 1


def test_an_unsigned_message_reaches_no_handler(security):
    sec, _ = security
    sec.take(TOPIC, _waypoint(2, 33), 'waypoint', lambda m: pytest.fail('handled'))
    assert sec.refusals.counts['unauthenticated'] == 1
