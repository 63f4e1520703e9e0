"""state_form: a GlobalState's fields as arrays (StateIn.from_msg) and the one check of their
form (state_problem), each malformation named in its reason."""
import dataclasses

import numpy as np
import pytest
from builtin_interfaces.msg import Time

from smog_common.convert import map_msg, points
from smog_common.grid import Grid
from smog_common.state_form import StateIn, grid_text, state_problem
from smog_msgs.msg import GlobalState, PollutionMap

GRID = Grid(4, 3, 50.0, (100.0, -200.0))     # not square: a transposition would show
OTHER = Grid(5, 3, 50.0, (100.0, -200.0))
IDS = ['drone_0', 'drone_1']
CELLS = np.array([0, 11])


def message(**fields) -> GlobalState:
    """A well-formed state of two active drones on GRID, with `fields` replaced."""
    m = GlobalState(episode=2, step=3, drone_ids=IDS, positions=points(GRID.centre(CELLS)),
                    budgets=[400.0, 350.0], active=[True, True], done=False,
                    analysis=map_msg(GRID, np.linspace(0.0, 11.0, GRID.n), Time()),
                    variance=map_msg(GRID, np.full(GRID.n, 0.5), Time()))
    for name, value in fields.items():
        setattr(m, name, value)
    return m


GOOD = StateIn.from_msg(message(), GRID.n)


def test_a_message_comes_in_as_arrays_and_is_well_formed():
    s = GOOD
    assert (s.key, s.drone_ids, s.done) == ((2, 3), tuple(IDS), False)
    np.testing.assert_array_equal(s.xy, GRID.centre(CELLS))
    np.testing.assert_array_equal(s.cells, CELLS)
    assert s.budgets.dtype == np.float64 and s.active.dtype == bool
    assert s.grid == s.variance_grid == GRID
    np.testing.assert_array_equal(s.x_a, np.linspace(0.0, 11.0, GRID.n).astype(np.float32))
    assert state_problem(s) is None and state_problem(s, GRID) is None


def test_fields_not_one_per_drone_are_refused_before_the_maps_are_converted():
    # No map either (0 x 0): the per-drone fields are named, as the report always named them.
    with pytest.raises(ValueError, match='drone_ids, positions, budgets and active differ in '
                                         'length: 2 drone ids, 0 positions, 0 budgets, 0 active'):
        StateIn.from_msg(GlobalState(episode=0, step=0, drone_ids=IDS), GRID.n)


@pytest.mark.parametrize('name, bad, why', [
    ('analysis', PollutionMap(width=4, height=3, resolution=50.0, data=[1.0] * 5),
     'analysis: map has 5 values for 4 x 3 cells'),
    ('variance', map_msg(OTHER, np.ones(OTHER.n), Time()),
     'variance: map of 5 x 3 cells, more than the 12 allowed'),
    ('analysis', PollutionMap(width=0, height=3, resolution=50.0),
     'analysis: Grid.width must be >= 1'),
])
def test_a_map_it_cannot_convert_is_named(name, bad, why):
    with pytest.raises(ValueError, match=why):
        StateIn.from_msg(message(**{name: bad}), GRID.n)


def _with(name, i, value):
    v = getattr(GOOD, name).copy()
    v[i] = value
    return dataclasses.replace(GOOD, **{name: v})


SMALL = Grid(2, 3, 50.0, (100.0, -200.0))
# name: (the state, the known grid, what its reason says)
MALFORMED = {
    'negative step': (dataclasses.replace(GOOD, step=-1), None, 'step -1 is not an integer >= 0'),
    'episode a bool': (dataclasses.replace(GOOD, episode=True), None, 'episode True is not'),
    'fewer budgets': (dataclasses.replace(GOOD, budgets=GOOD.budgets[:1]), None,
                      '2 drone ids, 2 positions, 1 budgets, 2 active flags'),
    'no drones': (dataclasses.replace(GOOD, drone_ids=(), xy=np.zeros((0, 2)),
                                      budgets=np.zeros(0), active=np.zeros(0, bool)),
                  None, 'no drones'),
    'ids not distinct': (dataclasses.replace(GOOD, drone_ids=('drone_0',) * 2), None,
                         "drone ids not distinct: ['drone_0', 'drone_0']"),
    'variance on another grid': (dataclasses.replace(GOOD, variance_grid=OTHER), None,
                                 f'analysis on a {grid_text(GRID)}, variance on a '
                                 f'{grid_text(OTHER)}'),
    'not the known grid': (GOOD, OTHER, f'maps on a {grid_text(GRID)}, not the '
                                        f'{grid_text(OTHER)} of this mission'),
    'short analysis': (dataclasses.replace(GOOD, x_a=GOOD.x_a[:-1]), None,
                       '11 analysis and 12 variance values for 12 cells'),
    'a drone off the map': (_with('xy', 1, (99.0, 0.0)), None, 'a drone off the map: 1 point'),
    'a position NaN': (_with('xy', 0, (np.nan, 0.0)), None, 'a drone off the map'),
    'NaN analysis': (_with('x_a', 3, np.nan), None, '1 analysis values not finite'),
    'infinite variance': (_with('variance', 0, np.inf), None, '1 variance values not finite'),
    'negative variance': (_with('variance', 5, -1e-3), None, 'variance below 0: [-0.001]'),
    'NaN budget': (_with('budgets', 1, np.nan), None, '1 budget values not finite'),
    'negative budget': (_with('budgets', 0, -1.0), None, 'budget below 0: [-1.0]'),
    'done while drones fly': (dataclasses.replace(GOOD, done=True), None,
                              'done True with 2 of 2 drones active'),
    'not done, none active': (dataclasses.replace(GOOD, active=np.zeros(2, bool)), None,
                              'done False with 0 of 2 drones active'),
}


@pytest.mark.parametrize('name', sorted(MALFORMED))
def test_each_malformation_is_named(name):
    s, grid, why = MALFORMED[name]
    assert why in state_problem(s, grid)


def test_the_first_problem_is_named_shape_before_values():
    both = dataclasses.replace(_with('budgets', 0, -1.0), drone_ids=('drone_0',) * 2)
    assert state_problem(both).startswith('drone ids not distinct')


def test_without_a_known_grid_any_one_grid_will_do():
    s = StateIn.from_msg(message(analysis=map_msg(SMALL, np.ones(SMALL.n), Time()),
                                 variance=map_msg(SMALL, np.ones(SMALL.n), Time()),
                                 positions=points(SMALL.centre(np.array([0, 5])))), GRID.n)
    assert state_problem(s) is None
    assert 'not the 4 x 3 grid' in state_problem(s, GRID)


def test_done_with_every_drone_stopped_is_well_formed():
    done = dataclasses.replace(GOOD, active=np.zeros(2, bool), done=True)
    assert state_problem(done, GRID) is None
