"""The simulated drone's side of the slot protocol under bad and forged traffic: what it
flies, what it reports and what it re-sends (SimDrone + Resender, as drone_node composes
them, without ROS: flights take no time here)."""
import math

import numpy as np
import pytest

from smog_common.grid import Grid
from smog_common.resend import Resender
from smog_drone_sim.simdrone import Reading, Rejection, SimDrone

GRID = Grid(10, 10, 50.0)
TRUTH = np.arange(GRID.n, dtype=float)
BUDGET = 500.0


class Drone:
    """drone_node's protocol: a flown order drops the held reading, its reading is sent and
    held; a refused order whose key is the held reading's re-sends it."""

    def __init__(self, period_s=1.0):
        self.core = SimDrone('drone_0', GRID, TRUTH, speed=5.0, hover=5.0)
        self.sent = []
        self.resend = Resender(period_s, self.sent.append)
        self.now = 0.0

    def _answer(self, out, key):
        if isinstance(out, Rejection):
            self.resend.repeat(key, self.now)
        else:
            self.resend.drop()
            self.resend.send((out.episode, out.step), out, self.now)
        return out

    def start(self, episode, cells=(10,), budgets=(BUDGET,)):
        return self._answer(self.core.start(episode, ['drone_0'], list(cells), list(budgets)),
                            (episode, 0))

    def waypoint(self, episode, step, cell=0, land=False):
        return self._answer(self.core.fly(episode, step, cell, land), (episode, step))

    def wait(self, seconds):
        end = self.now + seconds
        while self.now < end:
            self.now = round(self.now + 0.25, 6)  # the node's timer: 4 ticks a period
            self.resend.tick(self.now)


def _landed_honestly(r: Reading, cell, budget):
    assert r.landed and math.isnan(r.ppm) and math.isfinite(r.budget_remaining)
    assert (r.cell, r.budget_remaining) == (cell, budget)


def test_a_forged_land_is_flown_reported_and_resent_until_the_slot_takes_it():
    d = Drone()
    d.start(0)
    forged = d.waypoint(0, 1, land=True)  # before the policy's own waypoint 1
    _landed_honestly(forged, 10, BUDGET)
    # The assimilator, still in slot 0, refused it as 'future': it comes again every period.
    d.wait(2.0)
    assert d.sent[1:] == [forged] * 3 and all(m is forged for m in d.sent[1:])
    # The policy's waypoint 1 comes: it cannot displace the landing, and re-sends it at once.
    real = d.waypoint(0, 1, 11)
    assert real.kind == 'conflict' and d.core.last is forged and d.sent[-1] is forged
    assert len(d.sent) == 5
    assert d.waypoint(0, 1, land=True).kind == 'duplicate' and len(d.sent) == 6
    assert d.waypoint(0, 2, 12).kind == 'landed' and len(d.sent) == 6
    # Re-sent until a newer episode starts; then its start reading is the held one.
    first = d.start(1)
    d.wait(1.0)
    assert d.sent[-2:] == [first, first] and forged not in d.sent[-2:]


def test_staying_put_lands_reports_nothing_sensed_and_is_resent():
    d = Drone()
    d.start(0)
    r = d.waypoint(0, 1, 10)  # its own cell: the env's illegal action, a landing
    assert r.illegal
    _landed_honestly(r, 10, BUDGET)
    d.wait(1.0)
    assert d.sent[-1] is r and len(d.sent) == 3


@pytest.mark.parametrize('cell', [100, -1, 10**6])
def test_an_off_grid_waypoint_is_refused_and_the_genuine_one_flown(cell):
    d = Drone()
    start = d.start(0)
    assert d.waypoint(0, 1, cell).kind == 'invalid'
    assert d.core.step == 0 and d.sent == [start]
    r = d.waypoint(0, 1, 11)
    assert (r.cell, r.landed) == (11, False)


def test_a_future_waypoint_is_not_flown_and_resends_nothing():
    d = Drone()
    start = d.start(0)
    for episode, step in [(0, 2), (0, 7), (1, 1)]:
        assert d.waypoint(episode, step, 11).kind == 'future'
    assert d.core.step == 0 and d.sent == [start]
    r = d.waypoint(0, 1, 11)  # the policy's own, once it comes
    assert (r.cell, r.ppm, r.landed) == (11, 11.0, False)


def test_a_duplicate_waypoint_is_not_flown_again_and_resends_the_reading_at_once():
    d = Drone()
    d.start(0)
    r = d.waypoint(0, 1, 11)
    d.wait(0.5)
    assert d.waypoint(0, 1, 11).kind == 'duplicate'
    assert d.sent[-1] is r and len(d.sent) == 3
    assert d.core.last is r and d.core.fleet.budgets[0] == r.budget_remaining
    # A newer waypoint flown: the older reading is never sent again.
    r2 = d.waypoint(0, 2, 12)
    assert d.waypoint(0, 1, 11).kind == 'stale'
    d.wait(1.0)
    assert r not in d.sent[3:] and d.sent[-1] is r2


def test_episode_starts_duplicate_stale_and_forged():
    d = Drone()
    start = d.start(0)
    assert d.start(0).kind == 'duplicate' and d.sent == [start, start]
    assert d.start(0, cells=(11,)).kind == 'conflict'  # the same episode, another plan
    assert d.core.fleet.cells[0] == 10 and d.core.plan == (('drone_0',), (10,), (BUDGET,))
    assert d.waypoint(0, 0, 11).kind == 'invalid'  # step 0 is the start, not a waypoint
    d.start(1)
    assert d.start(0).kind == 'stale' and d.sent[-1].episode == 1


def test_no_resend_when_off():
    d = Drone(period_s=0.0)
    d.start(0)
    r = d.waypoint(0, 1, land=True)
    d.wait(5.0)
    d.waypoint(0, 1, land=True)
    assert d.sent[-1] is r and len(d.sent) == 2
