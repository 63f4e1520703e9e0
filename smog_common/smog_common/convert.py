"""smog_msgs <-> numpy, vectorised (no per-element Python loops over map cells).

Imported by every node; the science modules never see a message.
"""
from __future__ import annotations

import array

import numpy as np
from geometry_msgs.msg import Point

from smog_msgs.msg import Observation, PollutionMap

from .grid import Grid

FRAME_ID = 'map'
# What a serialized map or state may carry besides its float32 cells: headers, names, units
# and the per-drone arrays of a fleet of dozens.
SLACK_BYTES = 1 << 16


def max_message_bytes(cells: int, maps: int) -> int:
    """The most bytes a serialized message of `maps` maps of `cells` cells can take: checked
    on the raw bytes, before anything is allocated for the content."""
    return 4 * maps * cells + SLACK_BYTES


def map_msg(grid: Grid, values, stamp, quantity='concentration', unit='ppm', z=0.0,
            frame_id=FRAME_ID) -> PollutionMap:
    """A PollutionMap of grid-ordered values (cell = row * width + col, row 0 south)."""
    v = np.asarray(values, dtype=np.float32).reshape(-1)
    if v.size != grid.n:
        raise ValueError(f'{v.size} values for a {grid.width} x {grid.height} grid')
    m = PollutionMap(width=grid.width, height=grid.height, resolution=float(grid.resolution),
                     quantity=quantity, unit=unit)
    m.header.stamp, m.header.frame_id = stamp, frame_id
    m.origin.x, m.origin.y, m.origin.z = float(grid.origin[0]), float(grid.origin[1]), float(z)
    m.data = array.array('f', v.tobytes())
    return m


def map_grid(msg: PollutionMap) -> Grid:
    return Grid(int(msg.width), int(msg.height), float(msg.resolution),
                (float(msg.origin.x), float(msg.origin.y)))


def map_values(msg: PollutionMap, max_cells: int | None = None) -> np.ndarray:
    """(width * height,) float64 values of a map; ValueError for a ragged map or one of more
    than max_cells cells, checked before anything is converted."""
    cells, size = msg.width * msg.height, len(msg.data)
    if size != cells:
        raise ValueError(f'map has {size} values for {msg.width} x {msg.height} cells')
    if max_cells is not None and cells > max_cells:
        raise ValueError(f'map of {msg.width} x {msg.height} cells, more than the '
                         f'{max_cells} allowed')
    v = np.frombuffer(msg.data, dtype=np.float32) if isinstance(msg.data, array.array) \
        else np.asarray(msg.data, dtype=np.float32)
    return v.astype(np.float64)


def points(xy, z=0.0) -> list:
    """(N, 2) ENU metres -> geometry_msgs/Point list (N is the fleet size, not the map's)."""
    return [Point(x=float(x), y=float(y), z=float(z)) for x, y in np.asarray(xy).reshape(-1, 2)]


def xy(pts) -> np.ndarray:
    return np.array([[p.x, p.y] for p in pts], dtype=np.float64).reshape(-1, 2)


def observation_msg(drone_id: str, r, z: float, stamp, frame_id=FRAME_ID) -> Observation:
    """The Observation of a drone's reading r (episode, step, cell, x, y, ppm,
    budget_remaining, landed: e.g. smog_drone_sim.simdrone.Reading) sensed at height z."""
    m = Observation(drone_id=drone_id, episode=r.episode, step=r.step, cell=r.cell, ppm=r.ppm,
                    budget_remaining=r.budget_remaining, landed=r.landed)
    m.header.stamp, m.header.frame_id = stamp, frame_id
    m.position.x, m.position.y, m.position.z = float(r.x), float(r.y), float(z)
    return m


def drone_id_from_namespace(namespace: str, given: str = '') -> str:
    """The drone's id: the parameter if given, else the last namespace component."""
    if given:
        return given
    name = namespace.rstrip('/').rsplit('/', 1)[-1]
    if not name:
        raise ValueError('no drone_id parameter and no namespace to take it from '
                         '(run in /drone_<i> or set drone_id)')
    return name
