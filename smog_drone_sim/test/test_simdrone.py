"""SimDrone: one drone's side of the slot protocol, without ROS."""
import math

import numpy as np
import pytest

from smog_common.grid import Grid
from smog_drone_sim.simdrone import Reading, Rejection, SimDrone

GRID = Grid(10, 10, 50.0)
TRUTH = np.arange(GRID.n, dtype=float)


def _drone(**kw):
    d = SimDrone('drone_1', GRID, TRUTH, speed=5.0, hover=5.0, **kw)
    r = d.start(0, ['drone_0', 'drone_1'], [0, 10], [120.0, 160.0])
    assert isinstance(r, Reading) and (r.step, r.cell, r.budget_remaining) == (0, 10, 160.0)
    assert r.ppm == 10.0 or kw.get('noise_std')
    return d


def test_flies_senses_and_pays_distance():
    d = _drone()
    r = d.fly(0, 1, 12, False)
    assert (r.cell, r.ppm, r.budget_remaining, r.landed) == (12, 12.0, 60.0, False)
    assert r.flight_s == 100.0 / 5.0 + 5.0 and (r.x, r.y) == (125.0, 75.0)


def test_unaffordable_move_lands_and_landed_stays_landed():
    d = _drone()
    r = d.fly(0, 1, 99, False)
    assert r.landed and math.isnan(r.ppm) and r.budget_remaining == 160.0 and r.cell == 10
    assert isinstance(d.fly(0, 2, 11, False), Rejection)
    assert d.fly(0, 2, 11, False).kind == 'landed'


def test_keys():
    d = _drone()
    assert d.fly(0, 2, 11, False).kind == 'future'
    assert d.fly(1, 1, 11, False).kind == 'future'
    assert d.fly(0, 1, 11, False).cell == 11
    assert d.fly(0, 1, 11, False).kind == 'duplicate'
    assert d.start(0, ['drone_0', 'drone_1'], [0, 10], [120.0, 160.0]).kind == 'duplicate'
    assert d.start(0, ['drone_1'], [5], [100.0]).kind == 'conflict'  # the same key, another plan
    assert d.start(1, ['drone_0'], [5], [100.0]).kind == 'invalid'
    # Two drones of one name: a deadlock (only one of them could ever be heard), refused.
    twice = d.start(1, ['drone_0', 'drone_0', 'drone_1'], [1, 2, 3], [100.0] * 3)
    assert twice.kind == 'invalid' and 'not distinct' in twice.reason and d.episode == 0
    assert SimDrone('x', GRID, TRUTH).fly(0, 1, 3, False).kind == 'not_started'


def test_illegal_waypoint_lands_and_says_so():
    d = _drone()
    r = d.fly(0, 1, 10, False)  # the current cell is not a move
    assert r.illegal and r.landed and math.isnan(r.ppm)
    d = _drone()
    assert d.fly(0, 1, 100, False).kind == 'invalid'  # off the grid: no action, not flown
    assert d.step == 0 and d.fly(0, 1, 11, False).cell == 11


def test_noise_streams_match_the_env_per_drone():
    from smog_drone_sim.sensor import Sensor, drone_sensor_seeds
    d = _drone(noise_std=2.0, seed=7)
    ref = Sensor(TRUTH, 2.0, drone_sensor_seeds(7, 2, episode=0)[1])
    assert d.last.ppm == ref.read(10)
    assert d.fly(0, 1, 11, False).ppm == ref.read(11)


def test_a_bad_episode_start_is_refused_whole_and_changes_nothing():
    d = _drone()
    for cells, budgets in [([0, 999], [1.0, 1.0]), ([0, 5], [-5.0, 1.0]),
                           ([0, 5], [1.0, float('nan')]), ([0], [1.0, 1.0])]:
        r = d.start(1, ['drone_0', 'drone_1'], cells, budgets)
        assert isinstance(r, Rejection) and r.kind == 'invalid', (cells, budgets)
    assert d.episode == 0 and d.fleet.cells[0] == 10 and d.fly(0, 1, 12, False).cell == 12


def test_noise_differs_between_episodes():
    d = _drone(noise_std=2.0, seed=7)
    first = d.last.ppm
    assert d.start(1, ['drone_0', 'drone_1'], [0, 10], [120.0, 160.0]).ppm != first


def test_a_drone_behind_the_record_resumes_from_it_and_flies_on():
    """Restarted mid-episode, the re-sent start puts the drone at step 0: the assimilator's
    record at step 2 puts it where the record says, and it flies step 3 from there."""
    d = _drone()
    assert d.behind(0, 2) and not d.behind(0, 0) and not d.behind(1, 2)
    d.resume(0, 2, 12, 60.0, False)
    assert (d.step, d.last.cell, d.last.budget_remaining) == (2, 12, 60.0)
    assert math.isnan(d.last.ppm) and not d.behind(0, 2)
    assert d.fly(0, 2, 13, False).kind == 'stale'   # the step taken from the record
    assert d.fly(0, 4, 13, False).kind == 'future'
    r = d.fly(0, 3, 13, False)
    assert (r.step, r.cell, r.ppm, r.budget_remaining) == (3, 13, 13.0, 10.0)


def test_a_landed_drone_is_never_behind_the_record():
    """The slots after its landing are the others': a clean mission's end is no resumption."""
    d = _drone()
    assert d.fly(0, 1, 0, True).landed
    assert not d.behind(0, 5)


def test_a_record_not_ahead_or_not_takeable_changes_nothing():
    d = _drone()
    d.fly(0, 1, 11, False)
    before = d.last
    with pytest.raises(ValueError, match='not ahead'):
        d.resume(0, 1, 12, 60.0, False)
    with pytest.raises(ValueError, match='off the 100-cell grid'):
        d.resume(0, 2, 100, 60.0, False)
    with pytest.raises(ValueError, match='budget'):
        d.resume(0, 2, 12, 161.0, False)
    assert d.last is before and d.step == 1
    d.resume(0, 2, 11, 110.0, True)   # lost or landed in the record: it stays down
    assert d.fly(0, 3, 12, False).kind == 'landed'
