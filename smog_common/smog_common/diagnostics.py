"""Refused messages, counted by kind and logged once with their reason, for /diagnostics.

Every node refuses what it cannot use (stale, future, duplicate, invalid ...) the same way:
a duplicate is routine and logged at debug, a 'conflict' (two different messages under one
protocol key, both proven to come from their sender: it equivocates, or its key is stolen) is
an alarm at error, anything else is a warning a person should see.
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass


@dataclass(frozen=True)
class Verdict:
    """A core's judgement of one message: 'accepted', or the kind of refusal and why."""

    kind: str
    reason: str = ''

    @property
    def accepted(self) -> bool:
        return self.kind == 'accepted'


class Refusals:
    """Counters of a node's refusals (and of anything else it counts), and the log line."""

    # Refusals logged, to say each once: a re-sent message refused again is counted only.
    # Bounded: a long mission's refusals of distinct keys would otherwise pile up.
    SAID_MAX = 4096

    def __init__(self, logger, kinds=(), counts: Counter | None = None):
        self.logger = logger
        # A core that counts its own verdicts (the coordinator) shares its Counter here.
        self.counts = Counter() if counts is None else counts
        self.counts.update({k: 0 for k in kinds})  # reported from the start, even at 0
        self.refused = 0   # refusals made by refuse() and log() (counts holds other tallies too)
        self._said: set = set()

    def refuse(self, kind: str, what: str, reason: str) -> None:
        self.counts[kind] += 1
        self.log(kind, what, reason)

    def log(self, kind: str, what: str, reason: str) -> None:
        """Log a refusal that was counted elsewhere (by a core's own verdict), the first time
        it is made for its reason."""
        self.refused += 1
        if (kind, what, reason) in self._said:
            return
        if len(self._said) >= self.SAID_MAX:
            self._said.clear()
        self._said.add((kind, what, reason))
        # One call site per severity: rclpy fixes a call site's severity at its first call.
        if kind == 'duplicate':
            self.logger.debug(f'{what} refused ({kind}): {reason}')
        elif kind == 'conflict':
            self.logger.error(f'{what} refused ({kind}): {reason}')
        else:
            self.logger.warning(f'{what} refused ({kind}): {reason}')

    def count(self, kind: str) -> None:
        self.counts[kind] += 1


def diagnostics_msg(node_name: str, counters: dict, stamp, message='ok', level=0):
    """A diagnostic_msgs/DiagnosticArray with one status carrying the node's counters."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    arr = DiagnosticArray()
    arr.header.stamp = stamp
    arr.status = [DiagnosticStatus(level=bytes([level]), name=node_name, message=message,
                                   hardware_id=node_name,
                                   values=[KeyValue(key=str(k), value=str(v))
                                           for k, v in sorted(counters.items())])]
    return arr
