"""convert.map_values: a map's size is checked, against its own shape and a limit, before
anything is converted."""
import array

import numpy as np
import pytest
from builtin_interfaces.msg import Time

from smog_common.convert import map_msg, map_values
from smog_common.grid import Grid
from smog_msgs.msg import PollutionMap

GRID = Grid(4, 3, 50.0, (100.0, -200.0))


def test_values_come_back_in_cell_order_as_float64():
    values = np.linspace(0.0, 11.0, GRID.n)
    m = map_msg(GRID, values, Time(sec=7))
    out = map_values(m, max_cells=GRID.n)
    assert out.dtype == np.float64
    np.testing.assert_array_equal(out, values.astype(np.float32))


@pytest.mark.parametrize('data', [[1.0] * 11, [1.0] * 13, []])
def test_a_ragged_map_is_refused(data):
    m = PollutionMap(width=4, height=3, data=data)
    with pytest.raises(ValueError, match=f'map has {len(data)} values for 4 x 3 cells'):
        map_values(m)


def test_a_map_over_the_limit_is_refused():
    m = PollutionMap(width=4, height=3)
    m.data = array.array('f', bytes(4 * 12))
    assert map_values(m, max_cells=12).shape == (12,)
    with pytest.raises(ValueError, match='map of 4 x 3 cells, more than the 11 allowed'):
        map_values(m, max_cells=11)


def test_width_and_height_are_not_trusted_for_the_count():
    # 65536 x 65536 cells claimed, 4 values sent: refused without allocating width * height.
    m = PollutionMap(width=65536, height=65536, data=[1.0] * 4)
    with pytest.raises(ValueError, match='4 values for 65536 x 65536 cells'):
        map_values(m, max_cells=10 ** 6)
