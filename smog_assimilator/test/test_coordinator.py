"""Coordinator: the slot protocol's bookkeeping (keys, duplicates, loss), without ROS."""
import math

import numpy as np
import pytest

from smog_assimilator.assimilation import Assimilation
from smog_assimilator.coordinator import Coordinator, ObservationIn
from smog_drone_sim.grid import Grid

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
    assert out.step == 0 and out.active.all() and not out.done and math.isnan(out.result.team_reward)
    assert c.step == 1


def test_keys_duplicates_and_bad_readings_are_refused_and_counted():
    c = _coord(start_cells=[3, 4])
    c.begin_episode(0.0)
    o = _obs('drone_0', 0, 0, 3)
    assert c.offer(o, 0).kind == 'accepted'
    assert c.offer(o, 0).kind == 'duplicate'
    assert c.offer(_obs('drone_0', 0, 0, 3, ppm=6.0), 0).kind == 'invalid'  # a different reading
    assert c.offer(_obs('drone_9', 0, 0, 3), 0).kind == 'unknown'
    assert c.offer(_obs('drone_1', 1, 0, 4), 0).kind == 'future'
    assert c.offer(_obs('drone_1', 0, 1, 4), 0).kind == 'future'
    assert c.offer(_obs('drone_1', 0, 0, 400), 0).kind == 'invalid'
    assert c.offer(_obs('drone_1', 0, 0, 4, ppm=float('nan')), 0).kind == 'invalid'
    assert c.offer(_obs('drone_1', 0, 0, 4, ppm=-1.0), 0).kind == 'invalid'
    assert c.offer(_obs('drone_1', 0, 0, 4, budget=float('inf')), 0).kind == 'invalid'
    assert c.offer(_obs('drone_1', 0, 0, 4), 0).accepted
    c.close_slot(1.0)
    assert c.offer(_obs('drone_1', 0, 0, 4), 2).kind == 'stale'
    assert c.counters == {'accepted': 2, 'duplicate': 1, 'invalid': 5, 'unknown': 1,
                          'future': 2, 'stale': 1}


def test_silent_drone_is_lost_and_landing_ends_the_episode():
    c = _coord(start_cells=[3, 4], silence_s=2.0)
    c.begin_episode(0.0)
    c.offer(_obs('drone_0', 0, 0, 3), 0.5)
    c.heard('drone_1', 1.5)
    assert c.silent(3.0) == [] and c.silent(3.6) == ['drone_1']
    out = c.close_slot(3.6)
    assert out.lost_now == ('drone_1',) and list(out.active) == [True, False]
    assert c.offer(_obs('drone_1', 0, 1, 5), 4.0).kind == 'stale'  # lost stays lost
    assert c.offer(_obs('drone_0', 0, 1, 13, budget=1850.0), 4.0).accepted
    out = c.close_slot(4.1)
    assert out.result.rewards[1] == 0 and out.budgets[0] == 1850.0 and not out.done
    c.offer(_obs('drone_0', 0, 2, 13, ppm=float('nan'), landed=True), 5.0)
    out = c.close_slot(5.1)
    assert out.done and not out.result.sensed.any()
    assert c.begin_episode(6.0).episode == 1 and c.expected.all()


def test_random_starts_follow_the_seed_like_the_env():
    a, b = _coord(seed=4), _coord(seed=4)
    starts = [a.begin_episode(0).start_cells.tolist() for _ in range(3)]
    assert starts == [b.begin_episode(0).start_cells.tolist() for _ in range(3)]
    assert len({tuple(s) for s in starts}) == 3 and all(len(set(s)) == 2 for s in starts)


def test_configuration_errors():
    with pytest.raises(ValueError, match='distinct'):
        Coordinator(GRID, Assimilation(X_B, GRID.coords, 2), ('a', 'a'), 100.0)
    with pytest.raises(ValueError, match='start_cells'):
        _coord(start_cells=[3, 400])
    with pytest.raises(ValueError, match='silence_s'):
        _coord(silence_s=0)
