"""The mission's grid (MissionConfig.grid_width, grid_height, resolution): its one source,
refused out of range with the parameter's name, and the check of a field against it."""
import argparse
from types import SimpleNamespace

import pytest

from smog_common.grid import Grid
from smog_common.mission import MissionConfig, check_grid, grid_size, mission_grid


def test_the_default_grid_is_the_papers():
    assert MissionConfig().grid == Grid(10, 10, 50.0) == Grid()
    m = MissionConfig(grid_width=20, grid_height=15, resolution=30)
    assert m.grid == Grid(20, 15, 30.0) and m.grid.describe() == '20 x 15 cells of 30 m'


@pytest.mark.parametrize('field,value,why', [
    ('grid_width', 0, 'grid_width must be a whole number of cells >= 1, got 0'),
    ('grid_height', -3, 'grid_height must be a whole number of cells >= 1, got -3'),
    ('grid_width', 2.5, 'grid_width must be a whole number of cells >= 1, got 2.5'),
    ('grid_height', True, 'grid_height must be a whole number of cells >= 1, got True'),
    ('resolution', 0.0, 'resolution must be > 0, got 0.0 (m between cell centres)'),
    ('resolution', -50.0, 'resolution must be > 0, got -50.0'),
    ('resolution', float('inf'), 'resolution must be > 0, got inf'),
])
def test_a_bad_grid_is_refused_by_name(field, value, why):
    with pytest.raises(ValueError, match=why.replace('(', r'\(').replace(')', r'\)')):
        MissionConfig(**{field: value})
    # a node's parameters, by the same rule
    params = SimpleNamespace(**{'grid_width': 10, 'grid_height': 10, 'resolution': 50.0,
                                field: value})
    with pytest.raises(ValueError, match=field):
        mission_grid(params)


def test_a_fleet_larger_than_the_grid_is_refused():
    with pytest.raises(ValueError, match=r"n_drones \(3\) must not exceed the grid's 2 cells"):
        MissionConfig(grid_width=2, grid_height=1)
    assert MissionConfig(n_drones=2, grid_width=2, grid_height=1).grid.n == 2


def test_a_field_on_another_grid_is_refused_naming_both():
    mission = Grid(20, 15, 30.0)
    check_grid(Grid(20, 15, 30.0, (1000.0, 2000.0)), mission, 'x')   # its own origin: fine
    with pytest.raises(ValueError) as e:
        check_grid(Grid(), mission, 'field file f.csv')
    assert str(e.value) == ("field file f.csv is on a grid of 10 x 10 cells of 50 m; the "
                            "mission's is 20 x 15 cells of 30 m (set grid_width, grid_height "
                            "and resolution to the file's)")
    with pytest.raises(ValueError, match='25 m'):
        check_grid(Grid(20, 15, 25.0), mission, 'x')


def test_grid_size_reads_width_x_height():
    assert grid_size('20x15') == (20, 15) and grid_size(' 7X3 ') == (7, 3)
    for bad in ('20', '0x5', '20x-1', 'axb', '2.5x3', ''):
        with pytest.raises(argparse.ArgumentTypeError, match='WIDTHxHEIGHT'):
            grid_size(bad)
