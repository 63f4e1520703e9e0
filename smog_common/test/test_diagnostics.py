"""Refusals: counted by kind, logged at the right severity, also with rclpy's loggers."""
from collections import Counter

import rclpy.logging
import rclpy.time

from smog_common.diagnostics import Refusals, diagnostics_msg


def test_counts_and_shared_counter():
    shared = Counter({'accepted': 3})
    r = Refusals(rclpy.logging.get_logger('test_refusals_a'), ('flown',), counts=shared)
    r.refuse('stale', 'waypoint', 'old')
    r.count('flown')
    assert shared == {'accepted': 3, 'stale': 1, 'flown': 1}
    msg = diagnostics_msg('n', r.counts, stamp=rclpy.time.Time().to_msg())
    assert {kv.key: kv.value for kv in msg.status[0].values} == {
        'accepted': '3', 'flown': '1', 'stale': '1'}


def test_duplicate_then_other_kinds_with_debug_enabled():
    # rclpy refuses a call site that changes severity; at DEBUG both kinds reach the logger.
    logger = rclpy.logging.get_logger('test_refusals_b')
    logger.set_level(rclpy.logging.LoggingSeverity.DEBUG)
    r = Refusals(logger)
    for kind in ('duplicate', 'stale', 'duplicate', 'invalid'):
        r.refuse(kind, 'observation', 'because')
    assert r.counts == {'duplicate': 2, 'stale': 1, 'invalid': 1}


class _Lines:
    """A logger that keeps its lines."""

    def __init__(self):
        self.lines = []

    def debug(self, line):
        self.lines.append(('debug', line))

    def warning(self, line):
        self.lines.append(('warning', line))

    def error(self, line):
        self.lines.append(('error', line))


def test_a_refusal_is_logged_once_for_its_reason_and_counted_every_time():
    log = _Lines()
    r = Refusals(log)
    for _ in range(50):   # a re-sent message, refused again and again
        r.refuse('stale', 'waypoint (episode 0, step 3)', 'step 3 already flown')
    r.refuse('stale', 'waypoint (episode 0, step 4)', 'step 4 already flown')
    r.refuse('conflict', 'observation', 'another reading of its key')
    assert r.counts == {'stale': 51, 'conflict': 1}
    assert [level for level, _ in log.lines] == ['warning', 'warning', 'error']
