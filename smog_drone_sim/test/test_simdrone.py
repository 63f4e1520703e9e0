"""SimDrone: one drone's side of the slot protocol, without ROS."""
import math

import numpy as np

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
    assert d.start(0, ['drone_1'], [5], [100.0]).kind == 'invalid'  # the same key, another plan
    assert d.start(1, ['drone_0'], [5], [100.0]).kind == 'invalid'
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
