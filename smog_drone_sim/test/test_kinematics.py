import math

import numpy as np
import pytest

from smog_common.grid import Grid
from smog_drone_sim.kinematics import LAND, Fleet, flight_position

G = Grid()


def fleet(budgets, start, speed=5.0, hover=3.0):
    f = Fleet(G, budgets, speed=speed, hover=hover)
    f.reset(start)
    return f


def test_move_pays_distance():
    f = fleet([1000.0], [0])
    r = f.step([22])  # (row 2, col 2): 100 sqrt 2 m
    assert r.cells.tolist() == [22] and r.moved.tolist() == [True]
    assert r.distances[0] == pytest.approx(100 * math.sqrt(2))
    assert r.budgets[0] == pytest.approx(1000 - 100 * math.sqrt(2))
    assert not r.landed.any() and not r.done


def test_exact_pay_moves_and_leaves_zero():
    f = fleet([50.0], [0])
    r = f.step([1])
    assert r.moved[0] and r.cells[0] == 1 and r.budgets[0] == 0.0 and not r.landed[0]
    # diagonal cost paid from a budget equal to it up to round-off
    f = fleet([math.hypot(50.0, 50.0) * (1 - 1e-15)], [0])
    r = f.step([11])
    assert r.moved[0] and r.budgets[0] == 0.0


def test_cannot_pay_becomes_land():
    f = fleet([49.9], [5])
    r = f.step([6])
    assert r.landed_now[0] and r.forced_land[0] and r.landed[0] and not r.moved[0]
    assert r.cells[0] == 5 and r.distances[0] == 0.0
    assert r.budgets[0] == 49.9  # kept, but useless
    assert r.slot_duration == 0.0 and r.done


def test_landed_stays_landed():
    f = fleet([200.0, 200.0], [0, 99])
    r = f.step([LAND, 98])
    assert r.landed.tolist() == [True, False] and r.landed_now.tolist() == [True, False]
    assert not r.forced_land.any()
    for target, other in ((1, 97), (LAND, 96), (50, 95)):
        r = f.step([target, other])
        assert r.landed[0] and not r.landed_now[0] and not r.moved[0]
        assert r.cells[0] == 0 and r.distances[0] == 0.0 and r.budgets[0] == 200.0
    assert r.cells[1] == 95 and r.budgets[1] == pytest.approx(0.0)


def test_land_flags():
    f = fleet([500.0, 500.0], [0, 1])
    r = f.step([10, 11], land_flags=[False, True])
    assert r.moved.tolist() == [True, False] and r.landed.tolist() == [False, True]


def test_slot_duration_is_max_move_plus_hover():
    f = fleet([1000.0, 1000.0, 1000.0], [0, 50, 99], speed=5.0, hover=3.0)
    r = f.step([2, 51, LAND])  # 100 m, 50 m, land
    np.testing.assert_allclose(r.move_times, [20.0, 10.0, 0.0])
    assert r.slot_duration == pytest.approx(100 / 5 + 3)
    r = f.step([LAND, LAND, 0])
    assert r.slot_duration == 0.0 and r.done


def test_forced_lander_does_not_lengthen_slot():
    f = fleet([1000.0, 10.0], [0, 99], speed=2.0, hover=1.0)
    r = f.step([1, 0])  # drone 1 asks for a 636 m move it cannot pay
    assert r.forced_land.tolist() == [False, True]
    assert r.slot_duration == pytest.approx(50 / 2 + 1)


def test_legal_mask():
    f = fleet([50.0, 1e9, 49.0], [55, 0, 33])
    m = f.legal_moves()
    assert m.shape == (3, 100)
    assert sorted(np.flatnonzero(m[0])) == [45, 54, 56, 65]  # the 4 neighbours at exactly 50 m
    assert not m[0, 55] and not m[1, 0] and m[1].sum() == 99   # current cell excluded
    assert not m[2].any()
    assert f.must_land().tolist() == [False, False, True]
    a = f.action_mask()
    assert a.shape == (3, 101)
    assert a[:, 100].tolist() == [False, False, True]
    f.step([45, LAND, LAND])
    assert not f.legal_moves()[1].any()
    assert f.action_mask()[1].tolist() == [False] * 100 + [True]


def test_corner_legal_mask():
    f = fleet([75.0], [0])
    assert sorted(np.flatnonzero(f.legal_moves()[0])) == [1, 10, 11]  # diagonal 70.7 m


def test_mask_matches_step():
    rng = np.random.default_rng(0)
    f = fleet(rng.uniform(0, 300, 8), rng.integers(0, 100, 8))
    m = f.legal_moves()
    targets = np.where(f.cells == 0, 1, 0)
    expect_move = m[np.arange(8), targets]
    r = f.step(targets)
    np.testing.assert_array_equal(r.moved, expect_move)
    np.testing.assert_array_equal(r.forced_land, ~expect_move)


def test_budget_accounting_over_an_episode():
    rng = np.random.default_rng(1)
    f = fleet([1000.0, 2000.0, 1500.0], [0, 45, 99])
    flown = np.zeros(3)
    for _ in range(200):
        m = f.legal_moves()
        targets = np.array([rng.choice(np.flatnonzero(row)) if row.any() else LAND for row in m])
        r = f.step(targets)
        flown += r.distances
        if r.done:
            break
    assert r.done
    np.testing.assert_allclose(flown + f.budgets, f.b_max)
    assert np.all(f.budgets < 50.0)  # each landed only once nothing was affordable


def test_reset_restores():
    f = fleet([100.0], [0])
    f.step([LAND])
    f.reset([7])
    assert f.active.all() and f.budgets[0] == 100.0 and f.cells[0] == 7
    f.reset([8], budgets=[30.0])
    assert f.budgets[0] == 30.0 and f.b_max[0] == 100.0
    np.testing.assert_array_equal(f.positions, [[425.0, 25.0]])


def test_before_reset_everyone_is_landed():
    f = Fleet(G, [100.0, 100.0])
    assert f.landed.all()
    assert f.step([1, 2]).slot_duration == 0.0


@pytest.mark.parametrize('targets,exc,match', [
    ([0], ValueError, 'stay'), ([100], ValueError, 'out of range'),
    ([-2], ValueError, 'out of range'),
    ([1, 2], ValueError, 'need 1 targets'), ([1.0], TypeError, 'integer'),
])
def test_bad_targets(targets, exc, match):
    f = fleet([100.0], [0])
    with pytest.raises(exc, match=match):
        f.step(targets)
    assert f.cells[0] == 0 and f.budgets[0] == 100.0  # nothing changed


@pytest.mark.parametrize('kwargs', [
    {'budgets': []}, {'budgets': [-1.0]}, {'budgets': [math.inf]}, {'budgets': [1.0], 'speed': 0.0},
    {'budgets': [1.0], 'hover': -1.0},
])
def test_fleet_validation(kwargs):
    with pytest.raises(ValueError):
        Fleet(G, **kwargs)


def test_reset_validation():
    f = Fleet(G, [1.0, 1.0])
    with pytest.raises(ValueError, match='need 2 start cells'):
        f.reset([0])
    with pytest.raises(ValueError, match='out of range'):
        f.reset([0, 100])


def test_flight_position():
    a, b = np.array([0.0, 0.0]), np.array([30.0, 40.0])  # 50 m
    np.testing.assert_allclose(flight_position(a, b, 5.0, 5.0), [15.0, 20.0])
    np.testing.assert_allclose(flight_position(a, b, 5.0, 99.0), b)
    np.testing.assert_allclose(flight_position(a, a, 5.0, 1.0), a)
    starts = np.zeros((2, 2))
    np.testing.assert_allclose(flight_position(starts, [[10, 0], [0, 20]], 1.0, 10.0),
                               [[10, 0], [0, 10]])
