"""BridgeDrone (the slot protocol of a real vehicle) and the sitl starter, without a vehicle."""
import math

import numpy as np
import pytest

from smog_common.grid import Grid
from smog_drone_sim import sitl
from smog_drone_sim.bridge import BridgeDrone, Order
from smog_drone_sim.geo import geodetic_to_enu
from smog_drone_sim.simdrone import Rejection

GRID = Grid()
TRUTH = np.arange(GRID.n, dtype=np.float64)
FRESH = {'age_s': 0.05, 'link_ok': True}


def _started(budget=120.0):
    d = BridgeDrone('drone_0', GRID, TRUTH, speed=5.0)
    order = d.start(0, ['drone_0'], [1], [budget])
    assert order == Order(0, 0, 1, False)
    return d


def test_readings_come_from_the_reported_position_and_the_flown_distance():
    d = _started()
    # Start cell: the flight there is free; the field is read where the vehicle is (cell 1).
    r0 = d.arrived((76.0, 24.0, 10.0), leg_m=300.0, **FRESH)
    assert (r0.step, r0.cell, r0.ppm, r0.budget_remaining) == (0, 1, 1.0, 120.0)
    assert d.waypoint(0, 1, 11, False) == Order(0, 1, 11, False)
    r1 = d.arrived((74.5, 76.2, 10.0), leg_m=53.0, **FRESH)  # a little more than the 50 m planned
    assert (r1.cell, r1.ppm, r1.x, r1.y) == (11, 11.0, 74.5, 76.2)
    assert r1.budget_remaining == pytest.approx(67.0)
    # 67 m left pays one 50 m move, not the 70.7 m diagonal: the budget rule lands it.
    land = d.waypoint(0, 2, 22, False)
    assert land.land and land.step == 2
    r2 = d.landed_reading(land, (74.5, 76.2, 10.0))
    assert r2.landed and math.isnan(r2.ppm) and r2.budget_remaining == pytest.approx(67.0)


def test_orders_are_keyed_and_refused_like_the_simulated_drone():
    d = _started()
    assert d.waypoint(0, 1, 11, False).kind == 'busy'  # still flying to the start
    d.arrived((75.0, 25.0, 10.0), 0.0, **FRESH)
    assert d.waypoint(0, 2, 11, False).kind == 'future'
    assert d.waypoint(1, 1, 11, False).kind == 'future'
    d.waypoint(0, 1, 11, False)
    assert d.waypoint(0, 1, 11, False).kind == 'duplicate'  # a replay while flying it
    d.arrived((75.0, 75.0, 10.0), 50.0, **FRESH)
    assert d.waypoint(0, 1, 11, False).kind == 'duplicate'
    illegal = d.waypoint(0, 2, 11, False)  # its own cell: not a move
    assert illegal.land and illegal.illegal


@pytest.mark.parametrize('cell, land', [(0, True), (1, False)])
def test_forged_and_illegal_waypoints_land_and_report_nothing_sensed(cell, land):
    d = _started()
    d.arrived((75.0, 25.0, 10.0), 0.0, **FRESH)
    order = d.waypoint(0, 1, cell, land)  # a forged land, its own cell
    assert order.land and order.illegal == (not land) and d.pending is None
    r = d.landed_reading(order, (75.0, 25.0, 10.0))
    assert r.landed and math.isnan(r.ppm) and (r.cell, r.budget_remaining) == (1, 120.0)
    assert d.waypoint(0, 1, 11, False).kind == 'conflict'  # the real one comes: no displacing
    assert d.waypoint(0, 1, cell, land).kind == 'duplicate'
    assert d.plan.last is r
    unknown = d.landed_reading(d.force_land() or order, (math.nan,) * 3)
    assert unknown.landed and math.isnan(unknown.x) and unknown.cell == 1


@pytest.mark.parametrize('cell', [100, -1])
def test_an_off_grid_waypoint_is_refused_not_flown(cell):
    d = _started()
    d.arrived((75.0, 25.0, 10.0), 0.0, **FRESH)
    assert d.waypoint(0, 1, cell, False).kind == 'invalid' and d.pending is None
    assert d.waypoint(0, 1, 11, False).cell == 11


def test_waypoints_while_flying_are_judged_by_their_key():
    d = _started()
    d.arrived((75.0, 25.0, 10.0), 0.0, **FRESH)
    d.waypoint(0, 1, 11, False)
    assert d.waypoint(0, 1, 11, False).kind == 'duplicate'
    assert d.waypoint(0, 1, 12, False).kind == 'conflict'  # its key is taken: not displaced
    assert d.waypoint(0, 0, 11, False).kind == 'stale'
    assert d.waypoint(0, 2, 12, False).kind == 'busy'
    assert d.pending == Order(0, 1, 11, False)


def test_an_off_map_position_is_refused_not_a_reading():
    d = _started()
    r = d.arrived((-500.0, 25.0, 10.0), 0.0, **FRESH)
    assert isinstance(r, Rejection) and r.kind == 'off_map' and d.pending is None


@pytest.mark.parametrize('position, age_s, link_ok, kind', [
    ((math.nan, 25.0, 10.0), 0.05, True, 'no_position'),
    ((75.0, 25.0, math.inf), 0.05, True, 'no_position'),
    ((75.0, 25.0, 10.0), 1.5, True, 'stale_sample'),
    ((75.0, 25.0, 10.0), 0.05, False, 'stale_sample'),
])
def test_no_reading_without_a_fresh_position_and_the_distance_is_paid_later(
        position, age_s, link_ok, kind):
    d = _started()
    d.arrived((75.0, 25.0, 10.0), 0.0, **FRESH)
    order = d.waypoint(0, 1, 11, False)
    r = d.arrived(position, 52.0, age_s, link_ok)
    assert isinstance(r, Rejection) and r.kind == kind, r
    assert d.pending == order  # to be flown again for a fresh position
    assert d.waypoint(0, 1, 11, False).kind == 'duplicate'
    assert d.waypoint(0, 2, 12, False).kind == 'busy'
    r = d.arrived((75.5, 75.0, 10.0), 0.5, **FRESH)  # the second arrival, where it hovers
    assert (r.step, r.cell, r.ppm) == (1, 11, 11.0)
    assert r.budget_remaining == pytest.approx(120.0 - 52.5)  # both legs paid


def test_sitl_home_is_the_centre_of_its_cell_and_the_command_line(tmp_path):
    home = sitl.home_of(sitl.DEFAULT_ORIGIN, GRID, 12)
    e, n, _ = geodetic_to_enu(sitl.DEFAULT_ORIGIN, home[0], home[1], home[2])
    assert (e, n) == pytest.approx(tuple(GRID.centre(12)), abs=1e-6)
    binary = tmp_path / 'arducopter'
    binary.write_text('#!/bin/sh\n')
    binary.chmod(0o755)
    (tmp_path / 'copter.parm').write_text('')
    cmd = sitl.command(binary, 2, home, speedup=10)
    assert cmd[:9] == [str(binary), '--model', '+', '--speedup', '10', '-I', '2', '--sysid', '3']
    assert cmd[-2:] == ['--defaults', str(tmp_path / 'copter.parm')]


def test_sitl_binary_is_a_setting_with_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.delenv('SMOG_SITL_BINARY', raising=False)
    monkeypatch.setenv('PATH', str(tmp_path))
    with pytest.raises(FileNotFoundError, match='sitl_binary'):
        sitl.find_binary()
    with pytest.raises(FileNotFoundError, match='not an executable'):
        sitl.find_binary(str(tmp_path / 'missing'))
    monkeypatch.setenv('SMOG_SITL_BINARY', str(tmp_path / 'nope'))
    with pytest.raises(FileNotFoundError, match='SMOG_SITL_BINARY'):
        sitl.find_binary()


def test_landing_on_link_return_sticks_for_the_episode():
    d = _started()
    d.arrived((75.0, 25.0, 10.0), 0.0, **FRESH)
    d.waypoint(0, 1, 11, False)
    order = d.force_land()  # the pending flight becomes a landing
    assert order == Order(0, 1, 11, True)
    r = d.landed_reading(order, (75.0, 40.0, 6.0))
    assert r.landed and r.step == 1
    assert d.force_land() is None  # nothing pending: only grounded
    # A new episode flies again.
    assert not d.start(1, ['drone_0'], [3], [120.0]).land


def test_a_grounded_drone_answers_waypoints_with_landing():
    d = _started()
    d.arrived((75.0, 25.0, 10.0), 0.0, **FRESH)
    d.force_land()
    order = d.waypoint(0, 1, 11, False)
    assert order.land and order.step == 1
