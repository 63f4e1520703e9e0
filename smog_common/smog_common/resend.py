"""At-least-once delivery on the slot protocol: a drone's reading (the simulated drone and the
bridge) and a policy's waypoint are re-sent until the protocol moves on.

Told for a drone's reading; a policy's waypoint is the same, re-sent until a newer state comes.
A reading can be lost, or refused as 'future' by an assimilator that has not opened its slot
yet (a forged waypoint flown early); nothing else would ever send it again and the mission
would wait for it for ever. So the drone holds its latest Observation and publishes it again
every `period_s` until it flies a newer waypoint or a newer episode starts, and at once when a
waypoint or episode start with the reading's key comes again (the policy repeats its waypoint
while it has had no state: the reading may be lost). The held message is re-sent as it is,
header stamp included: the assimilator's duplicate test compares the fields, and an identical
message can only be a duplicate.
"""
from __future__ import annotations

import math
from collections.abc import Callable


class Resender:
    """The latest (key, message) a drone published, and when to publish it again. `publish`
    sends a message; times are seconds of a monotonic clock, given by the caller."""

    def __init__(self, period_s: float, publish: Callable):
        if not (math.isfinite(period_s) and period_s >= 0):
            raise ValueError(f'resend_s must be finite and >= 0 s (0 = never re-send), '
                             f'got {period_s!r}')
        self.period_s = float(period_s)
        self.publish = publish
        self.key = self.message = None
        self.resent = 0  # re-sends so far, for /diagnostics
        self._next = math.inf

    def send(self, key, message, now: float) -> None:
        """Publish `message`, keyed (episode, step): it replaces the held one."""
        self.publish(message)
        self.key, self.message = key, message
        self._next = now + self.period_s

    def drop(self) -> None:
        """The protocol moved on (a newer waypoint is being flown): nothing to re-send."""
        self.key = self.message = None
        self._next = math.inf

    def tick(self, now: float) -> None:
        """Re-send the held message if its period has passed."""
        if self.message is not None and self.period_s > 0 and now >= self._next:
            self._resend(now)

    def repeat(self, key, now: float) -> None:
        """The request for `key` came again: re-send now if it is the held message's key."""
        if self.message is not None and self.period_s > 0 and key == self.key:
            self._resend(now)

    def _resend(self, now: float) -> None:
        self.publish(self.message)
        self.resent += 1
        self._next = now + self.period_s
