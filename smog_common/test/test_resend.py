"""Resender: the at-least-once bookkeeping both drone nodes share, without ROS."""
import math

import pytest

from smog_common.resend import Resender


def _resender(period_s=1.0):
    sent = []
    return Resender(period_s, sent.append), sent


def test_resends_the_held_message_every_period_until_dropped():
    r, sent = _resender()
    r.send((0, 1), 'obs 1', now=10.0)
    for now in (10.0, 10.5, 10.99):
        r.tick(now)
    assert sent == ['obs 1']
    r.tick(11.0)
    r.tick(11.5)  # the next period starts at the re-send
    r.tick(12.0)
    assert sent == ['obs 1'] * 3 and r.resent == 2
    r.drop()  # a newer waypoint is flown
    r.tick(100.0)
    r.repeat((0, 1), 100.0)
    assert sent == ['obs 1'] * 3


def test_a_repeated_request_resends_at_once_and_only_for_the_held_key():
    r, sent = _resender()
    r.send((0, 1), 'obs 1', now=0.0)
    r.repeat((0, 2), 0.2)  # another key: a future or stale waypoint, nothing to answer
    r.repeat((1, 1), 0.2)
    assert sent == ['obs 1']
    r.repeat((0, 1), 0.3)
    assert sent == ['obs 1'] * 2
    r.tick(1.0)  # the period restarts at the repeat
    assert len(sent) == 2
    r.tick(1.3)
    assert len(sent) == 3


def test_a_newer_message_replaces_the_held_one():
    r, sent = _resender()
    r.send((0, 3), 'obs 3', 0.0)
    r.send((1, 0), 'episode 1 start', 0.5)
    r.tick(1.2)
    r.repeat((0, 3), 1.2)
    assert sent == ['obs 3', 'episode 1 start']
    r.tick(1.5)
    assert sent[-1] == 'episode 1 start' and r.key == (1, 0)


def test_period_zero_never_resends():
    r, sent = _resender(0.0)
    r.send((0, 1), 'obs 1', 0.0)
    r.tick(1e9)
    r.repeat((0, 1), 1e9)
    assert sent == ['obs 1'] and r.resent == 0


@pytest.mark.parametrize('period', [-1.0, math.nan, math.inf])
def test_a_bad_period_is_refused(period):
    with pytest.raises(ValueError, match='resend_s'):
        Resender(period, print)
