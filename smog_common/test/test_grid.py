import math

import numpy as np
import pytest

from smog_common.grid import Grid


def test_default_is_paper_geometry():
    g = Grid()
    assert (g.width, g.height, g.resolution, g.origin, g.n) == (10, 10, 50.0, (0.0, 0.0), 100)
    assert g.extent == (0.0, 500.0, 0.0, 500.0)


def test_coords_follow_contract_convention():
    g = Grid(width=4, height=3, resolution=10.0, origin=(100.0, -20.0))
    c = g.coords
    assert c.shape == (12, 2) and c.dtype == np.float64
    # cell = row * width + col, row 0 south, col 0 west, centres at +0.5 cell
    np.testing.assert_array_equal(c[0], [105.0, -15.0])
    np.testing.assert_array_equal(c[3], [135.0, -15.0])   # east end of the south row
    np.testing.assert_array_equal(c[4], [105.0, -5.0])    # one row north
    np.testing.assert_array_equal(c[11], [135.0, 5.0])
    assert g.coords is c  # cached
    with pytest.raises(ValueError):
        c[0, 0] = 1.0  # read-only: the cache is shared


def test_cell_of_nearest_and_vectorised():
    g = Grid()
    assert g.cell_of(25.0, 25.0) == 0
    assert g.cell_of(0.0, 0.0) == 0            # south-west corner of the map
    assert g.cell_of(500.0, 500.0) == 99        # north-east edge belongs to the last cell
    assert g.cell_of(74.9, 26.0) == 1
    assert g.cell_of(75.1, 125.0) == 21
    x, y = g.coords[:, 0], g.coords[:, 1]
    np.testing.assert_array_equal(g.cell_of(x, y), np.arange(100))
    np.testing.assert_array_equal(g.cell_of(x + 20.0, y - 20.0), np.arange(100))
    assert isinstance(g.cell_of(1.0, 1.0), int)


@pytest.mark.parametrize('x,y', [(-0.1, 10.0), (10.0, 500.1), (600.0, 600.0), (math.nan, 1.0)])
def test_cell_of_outside_map_raises(x, y):
    with pytest.raises(ValueError, match='outside the map'):
        Grid().cell_of(x, y)


def test_cell_of_reports_first_bad_point_in_array():
    with pytest.raises(ValueError, match=r'1 point\(s\)'):
        Grid().cell_of([10.0, -5.0], [10.0, 10.0])


def test_centre_and_distance():
    g = Grid()
    np.testing.assert_array_equal(g.centre(0), [25.0, 25.0])
    np.testing.assert_array_equal(g.centre([0, 99]), [[25.0, 25.0], [475.0, 475.0]])
    assert g.distance(0, 1) == 50.0
    assert g.distance(0, 11) == pytest.approx(50.0 * math.sqrt(2))
    assert g.distance(0, 99) == pytest.approx(450.0 * math.sqrt(2))
    np.testing.assert_allclose(g.distance([0, 0, 5], [1, 10, 5]), [50.0, 50.0, 0.0])
    np.testing.assert_allclose(g.distance(0, np.arange(100)), g.distances_from(0))
    assert g.distances_from([0, 1]).shape == (2, 100)


def test_row_col_round_trip():
    g = Grid(7, 5)
    cells = np.arange(g.n)
    r, c = g.row_col(cells)
    np.testing.assert_array_equal(g.cell_index(r, c), cells)
    assert g.cell_index(1, 2) == 9


@pytest.mark.parametrize('cell', [-1, 100, [3, 100]])
def test_bad_cells_raise(cell):
    with pytest.raises(ValueError, match='out of range'):
        Grid().centre(cell)


def test_float_cells_refused():
    with pytest.raises(TypeError):
        Grid().centre(1.0)


@pytest.mark.parametrize('kwargs,exc', [
    ({'width': 0}, ValueError), ({'height': -3}, ValueError), ({'width': 2.5}, TypeError),
    ({'width': True}, TypeError), ({'resolution': 0.0}, ValueError),
    ({'resolution': math.inf}, ValueError), ({'resolution': '50'}, TypeError),
    ({'origin': (0.0,)}, ValueError), ({'origin': (0.0, math.nan)}, ValueError),
])
def test_validation(kwargs, exc):
    with pytest.raises(exc):
        Grid(**kwargs)


def test_frozen_hashable_and_normalised():
    g = Grid(origin=[1, 2])
    assert g.origin == (1.0, 2.0)
    assert hash(g) == hash(Grid(origin=(1.0, 2.0)))
    assert g == Grid(origin=(1.0, 2.0))
    with pytest.raises(AttributeError):
        g.width = 3
