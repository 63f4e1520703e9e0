"""Coordinator.replay: a restarted assimilator's coordinator, rebuilt from the journal the
live one wrote, stands where the live one stood; a journal of another mission is refused."""
import dataclasses
import math

import numpy as np
import pytest

from smog_assimilator.assimilation import Assimilation
from smog_assimilator.coordinator import Coordinator, ObservationIn
from smog_assimilator.journal import Journal, JournalError
from smog_common.grid import Grid

GRID = Grid(10, 10, 50.0)
X_B = np.linspace(1.0, 40.0, GRID.n)
IDS = ('drone_0', 'drone_1', 'drone_2')


def coordinator(start_cells=(3, 4, 5)):
    return Coordinator(GRID, Assimilation(X_B, GRID.coords, 3), IDS, 2000.0,
                       start_cells=list(start_cells), max_missed=1)


class Live:
    """The node's live path: every accepted observation and decision journalled."""

    def __init__(self, path):
        self.core, self.journal, self.outcomes = coordinator(), Journal(path), []

    def begin(self, evaluation=False):
        plan = self.core.begin_episode(0.0)
        self.journal.write('begin', episode=plan.episode, start=plan.start_cells.tolist(),
                           evaluation=evaluation)

    def offer(self, drone, cell, ppm=5.0, spent=50.0, landed=False):
        i = IDS.index(drone)
        budget = float(self.core.budgets[i]) - (0.0 if landed else spent)
        o = ObservationIn(drone, self.core.episode, self.core.step, cell,
                          math.nan if landed else ppm, budget, landed)
        assert self.core.offer(o, 1.0).accepted
        self.journal.write('obs', o=list(dataclasses.astuple(o)))

    def skip(self, drones):
        self.core.skip(drones)
        self.journal.write('skip', drones=drones)

    def lost(self, drones):
        self.core.mark_lost(drones)
        self.journal.write('lost', drones=drones)

    def close(self):
        self.journal.write('close', episode=self.core.episode, step=self.core.step)
        self.outcomes.append(self.core.close_slot(1.0))


def mission(path):
    """An episode with a skip (its drone lost: max_missed 1) and a landing, the next one
    begun and half through its first slot."""
    live = Live(path)
    live.begin()
    for d, c in zip(IDS, (3, 4, 5)):
        live.offer(d, c)
    live.close()
    live.offer('drone_0', 13)
    live.offer('drone_1', 4, landed=True)
    live.skip(['drone_2'])
    live.close()
    live.offer('drone_0', 23, ppm=6.0)
    live.close()
    live.lost(['drone_0'])
    live.close()
    assert live.outcomes[-1].done
    live.begin()
    live.offer('drone_1', 4)
    live.journal.close()
    return live


def replayed(path, evaluation=False, start_cells=(3, 4, 5)):
    core, outcomes, begun = coordinator(start_cells), [], []

    def begin():
        begun.append(core.begin_episode(2.0))
        return evaluation

    core.replay(Journal(path), 3.0, begin, lambda: outcomes.append(core.close_slot(3.0)))
    return core, outcomes, begun


def test_the_replayed_coordinator_stands_where_the_live_one_stood(tmp_path):
    path = str(tmp_path / 'journal')
    live = mission(path)
    core, outcomes, begun = replayed(path)
    assert len(begun) == 2 and len(outcomes) == len(live.outcomes) == 4
    for a, b in zip(live.outcomes, outcomes):   # the same slots, bit for bit
        assert (a.episode, a.step, a.done) == (b.episode, b.step, b.done)
        for f in ('cells', 'budgets', 'active'):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
        for f in ('x_a', 'variance', 'rewards'):
            np.testing.assert_array_equal(getattr(a.result, f), getattr(b.result, f))
    lc = live.core
    assert (core.episode, core.step) == (lc.episode, lc.step) == (1, 0)
    for f in ('cells', 'budgets', 'active', 'lost', 'missed'):
        np.testing.assert_array_equal(getattr(core, f), getattr(lc, f))
    assert core.counters == lc.counters
    # The open slot holds drone_1's reading: its re-send is a duplicate, the others awaited.
    again = ObservationIn('drone_1', 1, 0, 4, 5.0, 1950.0, False)
    assert core.offer(again, 4.0).kind == 'duplicate' and not core.ready()


def test_an_episode_lost_drone_stays_lost_after_the_replay(tmp_path):
    path = str(tmp_path / 'journal')
    live = Live(path)
    live.begin()
    live.lost(['drone_2'])
    live.journal.close()
    core, outcomes, _ = replayed(path)
    assert list(core.lost) == [False, False, True] and outcomes == []
    assert core.expected.tolist() == [True, True, False]


@pytest.mark.parametrize('other', [dict(start_cells=(7, 8, 9)), dict(evaluation=True)])
def test_a_journal_of_another_mission_is_refused(tmp_path, other):
    path = str(tmp_path / 'journal')
    mission(path)
    with pytest.raises(JournalError, match=f"journal {path} is not this mission's: its "
                                           'episode 0 starts at'):
        replayed(path, **other)
