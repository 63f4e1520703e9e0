"""The policy's state gate: every kind of bad state or background is refused with its kind,
changes nothing, and the genuine state that follows is still answered."""
import dataclasses

import numpy as np
import pytest

from smog_common.convert import SLACK_BYTES
from smog_common.grid import Grid
from smog_common.state_form import StateIn
from smog_common.state_gate import StateGate
from smog_planner.planners.policies import make_policy
from smog_planner.planners.team_view import view_from_state

GRID = Grid(4, 3, 50.0, (100.0, -200.0))     # not square: a transposition would show
IDS = ('drone_0', 'drone_1', 'drone_2')
FULL = 500.0


def state(episode=0, step=0, cells=(0, 5, 11), budgets=(FULL,) * 3, active=(True,) * 3,
          grid=GRID, **changes) -> StateIn:
    cells, active = np.array(cells), np.array(active, bool)
    rng = np.random.default_rng([episode, step])
    s = StateIn(episode, step, IDS, grid.centre(cells), np.array(budgets, float), active,
                grid, grid, rng.uniform(0, 10, grid.n), rng.uniform(0, 1, grid.n),
                not active.any())
    return dataclasses.replace(s, **changes)


# One genuine episode: every drone moves one cell (50 m) per slot; drone_2 lands at step 1.
S0 = state()
S1 = state(step=1, cells=(1, 6, 11), budgets=(450.0, 450.0, FULL), active=(True, True, False))
S2 = state(step=2, cells=(2, 7, 11), budgets=(400.0, 400.0, FULL), active=(True, True, False))


def answer(gate, s):
    """What the node does with a state: judge it, and if accepted admit it and act."""
    v = gate.judge(s)
    if not v.accepted:
        return v, None
    observed = gate.admit(s)
    view = view_from_state(s.grid, s.episode, s.step, s.cells, s.budgets, s.active, s.x_a,
                           s.variance, x_b=gate.background, observed_cells=observed)
    return v, int(make_policy('random', seed=0).joint_actions(view)[0])


def snapshot(gate):
    return (gate.key, gate.grid, None if gate.background is None else gate.background.tolist(),
            {t: c.tolist() for t, c in gate.observed.items()})


def two_states():
    gate = StateGate('drone_0')
    for s in (S0, S1):
        assert answer(gate, s)[0].accepted
    return gate


def _xy(s, i, x, y):
    xy = s.xy.copy()
    xy[i] = (x, y)
    return xy


def _with(name, i, value, base=None):
    s = base or S2
    v = getattr(s, name).copy()
    v[i] = value
    return dataclasses.replace(s, **{name: v})


OTHER = Grid(5, 3, 50.0, (100.0, -200.0))
BAD_STATES = {
    # shape
    'fewer budgets': ('invalid', dataclasses.replace(S2, budgets=S2.budgets[:2])),
    'more positions': ('invalid', dataclasses.replace(S2, xy=np.vstack([S2.xy, S2.xy[:1]]))),
    'no drones': ('invalid', dataclasses.replace(S2, drone_ids=(), xy=np.zeros((0, 2)),
                                                 budgets=np.zeros(0), active=np.zeros(0, bool))),
    'ids not distinct': ('invalid', dataclasses.replace(S2, drone_ids=('drone_0',) * 3)),
    'not our drone': ('invalid', dataclasses.replace(S2, drone_ids=('drone_7', 'drone_1',
                                                                     'drone_2'))),
    'variance on another grid': ('invalid', dataclasses.replace(S2, variance_grid=OTHER)),
    'maps on another grid': ('invalid', state(step=2, cells=(2, 7, 11), grid=OTHER,
                                              budgets=S2.budgets, active=S2.active)),
    'another resolution': ('invalid', dataclasses.replace(
        S2, grid=Grid(4, 3, 40.0, GRID.origin), variance_grid=Grid(4, 3, 40.0, GRID.origin))),
    'short analysis': ('invalid', dataclasses.replace(S2, x_a=S2.x_a[:-1])),
    'position off the map': ('invalid', dataclasses.replace(S2, xy=_xy(S2, 0, 99.0, 0.0))),
    'position NaN': ('invalid', dataclasses.replace(S2, xy=_xy(S2, 1, np.nan, 0.0))),
    'negative episode': ('invalid', dataclasses.replace(S2, episode=-1)),
    # values
    'NaN analysis': ('invalid', _with('x_a', 3, np.nan)),
    'infinite variance': ('invalid', _with('variance', 0, np.inf)),
    'negative variance': ('invalid', _with('variance', 5, -1e-3)),
    'NaN budget': ('invalid', _with('budgets', 1, np.nan)),
    'negative budget': ('invalid', _with('budgets', 0, -1.0)),
    'done while drones fly': ('invalid', dataclasses.replace(S2, done=True)),
    'not done, none active': ('invalid', dataclasses.replace(
        S2, active=np.zeros(3, bool))),
    # order
    'stale step': ('stale', S0),
    'the answered key, other content': ('conflict', _with('x_a', 0, 99.0, S1)),
    'a step ahead of the next': ('future', dataclasses.replace(S2, step=3)),
    'step 10^9': ('future', dataclasses.replace(S2, step=10 ** 9)),
    'next episode before done': ('future', state(episode=1)),
    'two episodes ahead': ('future', state(episode=2)),
    # plausibility
    'another fleet': ('implausible', dataclasses.replace(S2, drone_ids=('drone_0', 'drone_2',
                                                                        'drone_1'))),
    'budget grew': ('implausible', _with('budgets', 0, 460.0)),
    'landed drone flies again': ('implausible', dataclasses.replace(
        S2, active=np.ones(3, bool), budgets=np.array([400.0, 400.0, 450.0]),
        xy=GRID.centre(np.array([2, 7, 10])))),
    'teleported': ('implausible', dataclasses.replace(S2, xy=GRID.centre(np.array([11, 7, 11])))),
}


@pytest.mark.parametrize('name', sorted(BAD_STATES))
def test_a_bad_state_is_refused_changes_nothing_and_the_genuine_one_is_answered(name):
    kind, bad = BAD_STATES[name]
    gate = two_states()
    before = snapshot(gate)
    v = gate.judge(bad)
    assert v.kind == kind, v
    assert v.reason
    assert snapshot(gate) == before
    v, action = answer(gate, S2)
    assert v.accepted and action is not None
    assert gate.key == (0, 2)
    assert gate.observed[2].tolist() == [2, 7]   # drone_2 landed: it senses nothing


def test_an_exact_repeat_is_a_duplicate():
    gate = two_states()
    before = snapshot(gate)
    assert gate.judge(dataclasses.replace(S1, xy=S1.xy.copy())).kind == 'duplicate'
    assert snapshot(gate) == before


def test_observed_cells_are_the_episodes_and_a_new_episode_starts_after_done():
    gate = StateGate('drone_1')
    done = state(step=3, cells=(2, 7, 11), budgets=(400.0, 400.0, FULL),
                 active=(False,) * 3)
    for s, seen in ((S0, [0, 5, 11]), (S1, [0, 5, 11, 1, 6]), (S2, [0, 5, 11, 1, 6, 2, 7]),
                    (done, [0, 5, 11, 1, 6, 2, 7])):
        assert gate.judge(s).accepted
        assert gate.admit(s).tolist() == seen
    assert gate.judge(state(episode=1, step=1)).kind == 'future'   # a new one starts at 0
    assert gate.judge(state(episode=2)).kind == 'future'
    assert gate.judge(dataclasses.replace(S2, step=4)).kind == 'implausible'  # it is over
    assert gate.judge(state(episode=1)).accepted
    assert gate.admit(state(episode=1)).tolist() == [0, 5, 11]
    assert gate.judge(S2).kind == 'stale'


def test_the_first_state_seen_may_be_anywhere():
    # A node that starts late joins the mission where it is.
    gate = StateGate('drone_0')
    assert answer(gate, dataclasses.replace(S2, episode=7))[0].accepted
    assert gate.key == (7, 2) and gate.grid == GRID


def test_a_skipped_drone_stays_where_it_was():
    # The assimilator's slot deadline: a drone that did not report keeps position and budget.
    gate = two_states()
    skipped = state(step=2, cells=(1, 7, 11), budgets=(450.0, 400.0, FULL),
                    active=(True, True, False))
    assert gate.judge(skipped).accepted


BAD_BACKGROUNDS = {
    'another grid': (OTHER, np.ones(OTHER.n)),
    'fewer values': (GRID, np.ones(GRID.n - 1)),
    'NaN': (GRID, np.where(np.arange(GRID.n) == 4, np.nan, 1.0)),
    'infinite': (GRID, np.full(GRID.n, np.inf)),
    'negative': (GRID, np.full(GRID.n, -2.0)),
}


@pytest.mark.parametrize('name', sorted(BAD_BACKGROUNDS))
def test_a_bad_background_is_refused_and_the_good_one_kept(name):
    gate = StateGate('drone_0')
    good = np.linspace(1.0, 12.0, GRID.n)
    assert gate.judge_background(GRID, good).accepted
    gate.admit_background(GRID, good)
    assert answer(gate, S0)[0].accepted
    before = snapshot(gate)
    v = gate.judge_background(*BAD_BACKGROUNDS[name])
    assert v.kind == 'invalid' and v.reason
    assert snapshot(gate) == before
    assert answer(gate, S1)[0].accepted
    np.testing.assert_array_equal(gate.background, good)


def test_a_background_again_is_a_duplicate_and_a_new_plume_replaces_it():
    gate = StateGate('drone_0')
    gate.admit_background(GRID, np.ones(GRID.n))
    assert gate.judge_background(GRID, np.ones(GRID.n)).kind == 'duplicate'
    assert gate.judge_background(GRID, np.full(GRID.n, 2.0)).accepted


def test_the_background_fixes_the_grid_before_any_state():
    gate = StateGate('drone_0')
    gate.admit_background(OTHER, np.ones(OTHER.n))
    assert gate.judge(S0).kind == 'invalid'
    assert gate.max_cells_now == OTHER.n


def test_size_limits_follow_the_known_grid():
    gate = StateGate('drone_0', max_cells=1000)
    assert gate.max_cells_now == 1000
    assert gate.max_bytes(2) == 8 * 1000 + SLACK_BYTES
    gate.admit(S0)
    assert gate.max_cells_now == GRID.n
    assert gate.max_bytes(1) == 4 * GRID.n + SLACK_BYTES


@pytest.mark.parametrize('bad', [0, -5, 2.5, True])
def test_max_cells_must_be_a_positive_integer(bad):
    with pytest.raises(ValueError, match='max_cells'):
        StateGate('drone_0', bad)


def test_the_form_alone_is_judged_whatever_came_before():
    """judge_form (the drone's): shape and values only, so a state far ahead of the last one
    taken passes, and a malformed one does not."""
    gate = StateGate('drone_0')
    gate.admit(S0)
    ahead = dataclasses.replace(S2, step=7)
    assert gate.judge(ahead).kind == 'future' and gate.judge_form(ahead).accepted
    done_flying = dataclasses.replace(S2, done=True)
    assert gate.judge_form(done_flying).kind == 'invalid'
    assert gate.judge_form(_with('budgets', 0, -1.0)).kind == 'invalid'
    assert gate.key == S0.key   # nothing judged changes the gate
