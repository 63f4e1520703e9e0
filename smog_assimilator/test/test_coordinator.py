"""Coordinator: the slot protocol's bookkeeping (keys, duplicates, loss), without ROS."""
import math

import numpy as np
import pytest

from smog_assimilator.assimilation import Assimilation
from smog_assimilator.coordinator import (
    Coordinator,
    ObservationIn,
    position_mismatch,
    status_position_refusal,
)
from smog_common.grid import Grid

GRID = Grid(10, 10, 50.0)
X_B = np.linspace(1.0, 40.0, GRID.n)
IDS = ('drone_0', 'drone_1')


def _coord(**kw):
    return Coordinator(GRID, Assimilation(X_B, GRID.coords, 2), IDS, 2000.0, **kw)


def _obs(d, e, t, cell, ppm=5.0, budget=1900.0, landed=False):
    return ObservationIn(d, e, t, cell, ppm, budget, landed)


def test_a_slot_closes_when_every_drone_reported():
    c = _coord(start_cells=[3, 4])
    plan = c.begin_episode(now=0.0)
    assert plan.episode == 0 and list(plan.start_cells) == [3, 4]
    assert c.offer(_obs('drone_0', 0, 0, 3), 0.1).accepted
    assert not c.ready()
    assert c.offer(_obs('drone_1', 0, 0, 4), 0.2).accepted and c.ready()
    out = c.close_slot(0.3)
    assert out.step == 0 and out.active.all() and not out.done
    assert math.isnan(out.result.team_reward)
    assert c.step == 1


def test_keys_and_duplicates_are_refused_and_counted():
    c = _coord(start_cells=[3, 4])
    c.begin_episode(0.0)
    o = _obs('drone_0', 0, 0, 3)
    assert c.offer(o, 0).kind == 'accepted'
    assert c.offer(o, 0).kind == 'duplicate'
    assert c.offer(_obs('drone_0', 0, 0, 3, ppm=6.0), 0).kind == 'conflict'  # a different reading
    assert c.offer(_obs('drone_9', 0, 0, 3), 0).kind == 'unknown'
    assert c.offer(_obs('drone_1', 1, 0, 4), 0).kind == 'future'
    assert c.offer(_obs('drone_1', 0, 1, 4), 0).kind == 'future'
    assert c.offer(_obs('drone_1', 0, 0, 4), 0).accepted
    c.close_slot(1.0)
    assert c.offer(_obs('drone_1', 0, 0, 4), 2).kind == 'duplicate'  # a late re-send
    assert c.offer(_obs('drone_1', 0, 0, 4, ppm=9.0), 2).kind == 'stale'
    assert c.counters == {'accepted': 2, 'duplicate': 2, 'conflict': 1, 'unknown': 1,
                          'future': 2, 'stale': 1}


@pytest.mark.parametrize('bad', [
    dict(cell=400), dict(cell=5),                 # off the grid; not the planned start cell
    dict(ppm=float('nan')), dict(ppm=-1.0), dict(ppm=1e308), dict(ppm=float('inf')),
    dict(budget=float('inf')), dict(budget=2500.0), dict(budget=-1.0),  # a budget cannot grow
])
def test_a_refused_reading_never_takes_the_place_of_the_genuine_one(bad):
    c = _coord(start_cells=[3, 4])
    c.begin_episode(0.0)
    c.offer(_obs('drone_0', 0, 0, 3), 0)
    fields = dict(cell=4, ppm=5.0, budget=1900.0) | bad
    assert c.offer(_obs('drone_1', 0, 0, fields['cell'], fields['ppm'], fields['budget']),
                   0).kind == 'invalid'
    assert not c.ready()
    assert c.offer(_obs('drone_1', 0, 0, 4, ppm=7.0), 0).accepted
    out = c.close_slot(1.0)
    assert list(out.result.sensed) == [True, True] and list(c.ppm) == [5.0, 7.0]


def test_implausible_readings_are_refused():
    from smog_assimilator.coordinator import Plausibility
    c = _coord(start_cells=[3, 4], plausibility=Plausibility(ppm_max=1000.0, max_ppm_per_m=2.0))
    c.begin_episode(0.0)
    assert c.offer(_obs('drone_0', 0, 0, 3, ppm=5e5), 0).kind == 'implausible'
    assert c.offer(_obs('drone_0', 0, 0, 3, ppm=10.0), 0).accepted
    c.offer(_obs('drone_1', 0, 0, 4), 0)
    c.close_slot(0.5)
    # 50 m to the next cell: at most 100 ppm of change
    assert c.offer(_obs('drone_0', 0, 1, 2, ppm=111.0), 1).kind == 'implausible'
    assert c.offer(_obs('drone_0', 0, 1, 2, ppm=109.0), 1).accepted
    assert c.counters['implausible'] == 2
    with pytest.raises(ValueError, match='ppm_max'):
        Plausibility(ppm_max=0)


def test_a_drone_past_the_slot_deadline_is_skipped_then_lost():
    c = _coord(start_cells=[3, 4], slot_timeout_s=5.0, max_missed=2)
    c.begin_episode(0.0)
    c.offer(_obs('drone_0', 0, 0, 3), 0.1)
    c.heard('drone_1', 4.9)              # heartbeats do not extend the deadline
    assert c.overdue(5.0) == [] and c.overdue(5.1) == ['drone_1']
    assert c.skip(['drone_1']) == [] and c.ready()
    assert c.offer(_obs('drone_1', 0, 0, 4), 5.2).kind == 'stale'   # too late
    out = c.close_slot(5.2)
    assert list(out.result.sensed) == [True, False] and out.active.all()
    assert list(out.cells) == [3, 4] and list(out.budgets) == [1900.0, 2000.0]
    c.offer(_obs('drone_0', 0, 1, 13, budget=1850.0), 6.0)
    assert c.overdue(10.0) == [] and c.overdue(10.3) == ['drone_1']
    assert c.skip(['drone_1']) == ['drone_1'] and list(c.lost) == [False, True]
    assert c.counters['missed_slot'] == 2
    out = c.close_slot(10.3)
    assert list(out.active) == [True, False]


def test_reporting_again_resets_the_missed_count():
    c = _coord(start_cells=[3, 4], slot_timeout_s=1.0, max_missed=2)
    c.begin_episode(0.0)
    c.offer(_obs('drone_0', 0, 0, 3), 0)
    c.skip(c.overdue(1.5))
    c.close_slot(1.5)
    c.offer(_obs('drone_0', 0, 1, 13), 2.0)
    c.offer(_obs('drone_1', 0, 1, 14), 2.0)   # flew on from its real cell
    c.close_slot(2.0)
    c.offer(_obs('drone_0', 0, 2, 23), 2.5)
    assert c.skip(c.overdue(3.5)) == [] and not c.lost.any()


def test_a_move_must_move():
    c = _coord(start_cells=[3, 4])
    c.begin_episode(0.0)
    c.offer(_obs('drone_0', 0, 0, 3), 0)
    c.offer(_obs('drone_1', 0, 0, 4), 0)
    c.close_slot(0.5)
    assert c.offer(_obs('drone_0', 0, 1, 3), 1).kind == 'invalid'
    assert c.offer(_obs('drone_1', 0, 1, 4, ppm=float('nan'), landed=True), 1).accepted


def test_silent_drone_is_lost_and_landing_ends_the_episode():
    c = _coord(start_cells=[3, 4], silence_s=2.0)
    c.begin_episode(0.0)
    c.offer(_obs('drone_0', 0, 0, 3), 0.5)
    c.heard('drone_1', 1.5)
    assert c.silent(3.0) == [] and c.silent(3.6) == ['drone_1']
    c.mark_lost(['drone_1'])
    out = c.close_slot(3.6)
    assert list(out.active) == [True, False] and list(c.lost) == [False, True]
    assert c.offer(_obs('drone_1', 0, 1, 5), 4.0).kind == 'stale'  # lost stays lost
    assert c.offer(_obs('drone_0', 0, 1, 13, budget=1850.0), 4.0).accepted
    out = c.close_slot(4.1)
    assert out.result.rewards[1] == 0 and out.budgets[0] == 1850.0 and not out.done
    assert c.offer(_obs('drone_0', 0, 2, 13, ppm=float('nan'), budget=1850.0, landed=True),
                   5.0).accepted
    out = c.close_slot(5.1)
    assert out.done and not out.result.sensed.any()
    assert c.begin_episode(6.0).episode == 1 and c.expected.all()


def test_one_silent_drone_does_not_take_the_others_with_it():
    ids = ('drone_0', 'drone_1', 'drone_2')
    c = Coordinator(GRID, Assimilation(X_B, GRID.coords, 3), ids, 2000.0, start_cells=[3, 4, 5],
                    silence_s=1.0)
    c.begin_episode(0.0)
    for d, cell in zip(ids, [3, 4, 5]):
        c.offer(_obs(d, 0, 0, cell), 0.1)
    c.close_slot(0.2)
    c.offer(_obs('drone_0', 0, 1, 13), 0.5)
    c.heard('drone_2', 1.4)               # still flying
    assert c.silent(1.5) == ['drone_1']
    c.mark_lost(c.silent(1.5))
    assert not c.ready()                  # drone_2 is still awaited
    c.offer(_obs('drone_2', 0, 1, 15), 1.8)
    out = c.close_slot(1.9)
    assert list(out.active) == [True, False, True] and list(c.lost) == [False, True, False]
    with pytest.raises(RuntimeError, match='before every awaited drone'):
        c.close_slot(2.0)


def test_random_starts_follow_the_seed_like_the_env():
    from smog_planner.env import SmogParallelEnv
    c = _coord(seed=4)
    env = SmogParallelEnv(n_drones=2)
    env_starts = []
    for seed in (4, None, None):
        env.reset(seed=seed)
        env_starts.append(env.fleet.cells.tolist())
    starts = [c.begin_episode(0).start_cells.tolist() for _ in range(3)]
    assert starts == env_starts
    assert len({tuple(s) for s in starts}) == 3 and all(len(set(s)) == 2 for s in starts)


def test_configuration_errors():
    with pytest.raises(ValueError, match='distinct'):
        Coordinator(GRID, Assimilation(X_B, GRID.coords, 2), ('a', 'a'), 100.0)
    with pytest.raises(ValueError, match='start_cells'):
        _coord(start_cells=[3, 400])
    with pytest.raises(ValueError, match='silence_s'):
        _coord(silence_s=0)
    with pytest.raises(ValueError, match='slot_timeout_s'):
        _coord(slot_timeout_s=float('nan'))
    with pytest.raises(ValueError, match='max_missed'):
        _coord(max_missed=0)
    with pytest.raises(ValueError, match='budgets'):
        Coordinator(GRID, Assimilation(X_B, GRID.coords, 2), IDS, -5.0)


def test_a_readings_position_must_lie_in_the_cell_it_names():
    grid = GRID
    x, y = grid.centre(12)
    assert position_mismatch(grid, 12, x, y, False) is None
    assert position_mismatch(grid, 12, x + 20.0, y - 20.0, False) is None   # within the cell
    assert 'in cell 13, not in cell 12' in position_mismatch(grid, 12, x + 30.0, y, False)
    assert 'outside the map' in position_mismatch(grid, 12, x + 1000.0, y, False)
    assert position_mismatch(grid, 12, float('nan'), y, False) is not None
    assert position_mismatch(grid, 12, float('nan'), float('nan'), True) is None  # unknown
    assert position_mismatch(grid, 12, x + 30.0, y, True) is not None


def test_a_status_far_off_the_map_is_no_vehicle_of_the_mission():
    reach = 10 * math.hypot(500.0, 500.0)   # ten map diagonals
    assert status_position_refusal(GRID, 250.0, 250.0) is None
    assert status_position_refusal(GRID, -300.0, 900.0) is None     # home off the map
    assert status_position_refusal(GRID, math.nan, math.nan) is None  # unknown
    assert 'off the map' in status_position_refusal(GRID, 1e9, -1e9)
    assert status_position_refusal(GRID, 500.0 + reach + 1.0, 0.0) is not None
    assert status_position_refusal(GRID, math.inf, 0.0) is not None
    assert status_position_refusal(GRID, math.nan, 0.0) is not None
