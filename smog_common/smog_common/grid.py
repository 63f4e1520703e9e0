"""Regular sensing grid of the monitored region (paper III.A: the n points of P).

Convention (docs/architecture.md, REP 103): cell = row * width + col, row 0 south, col 0 west;
cell centres in ENU metres x = origin_x + (col + 0.5) * resolution,
y = origin_y + (row + 0.5) * resolution. The map is the rectangle
[origin_x, origin_x + width * resolution] x [origin_y, origin_y + height * resolution].
"""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from functools import cached_property

import numpy as np

__all__ = ['Grid']


def _positive_int(name, value):
    # bool is an int subclass; Grid(width=True) is a bug, not a 1-wide grid.
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f'Grid.{name} must be an integer, got {value!r}')
    if value < 1:
        raise ValueError(f'Grid.{name} must be >= 1, got {value}')
    return int(value)


@dataclass(frozen=True)
class Grid:
    """A width x height grid of square cells, `resolution` metres apart.

    The default is the paper's FFT07 geometry: 10 x 10 detectors 50 m apart.
    """

    width: int = 10
    height: int = 10
    resolution: float = 50.0
    origin: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self):
        object.__setattr__(self, 'width', _positive_int('width', self.width))
        object.__setattr__(self, 'height', _positive_int('height', self.height))
        if isinstance(self.resolution, bool) or not isinstance(self.resolution, numbers.Real):
            raise TypeError(f'Grid.resolution must be a number, got {self.resolution!r}')
        res = float(self.resolution)
        if not (math.isfinite(res) and res > 0.0):
            raise ValueError(f'Grid.resolution must be finite and > 0 m, got {self.resolution!r}')
        object.__setattr__(self, 'resolution', res)
        try:
            ox, oy = (float(v) for v in self.origin)
        except (TypeError, ValueError):
            raise ValueError(f'Grid.origin must be two numbers (x, y), '
                             f'got {self.origin!r}') from None
        if not (math.isfinite(ox) and math.isfinite(oy)):
            raise ValueError(f'Grid.origin must be finite, got {self.origin!r}')
        # A tuple keeps the grid hashable (used as a cache key by background sampling).
        object.__setattr__(self, 'origin', (ox, oy))

    @property
    def n(self) -> int:
        return self.width * self.height

    def describe(self) -> str:
        """'20 x 15 cells of 30 m': how messages name a grid."""
        return f'{self.width} x {self.height} cells of {self.resolution:g} m'

    @property
    def shape(self) -> tuple[int, int]:
        """(height, width): reshaping a cell-ordered (n,) array by this gives row 0 = south."""
        return (self.height, self.width)

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of the map in metres."""
        ox, oy = self.origin
        return (ox, ox + self.width * self.resolution, oy, oy + self.height * self.resolution)

    @cached_property
    def coords(self) -> np.ndarray:
        """(n, 2) float64 cell centres [x, y], read-only (cached, shared by all callers)."""
        cells = np.arange(self.n)
        xy = self._centres(cells)
        xy.setflags(write=False)
        return xy

    def _centres(self, cells: np.ndarray) -> np.ndarray:
        row, col = np.divmod(cells, self.width)
        ox, oy = self.origin
        return np.stack([ox + (col + 0.5) * self.resolution,
                         oy + (row + 0.5) * self.resolution], axis=-1).astype(np.float64)

    def _check_cells(self, cell) -> np.ndarray:
        arr = np.asarray(cell)
        if arr.size == 0:
            return arr.astype(np.int64)
        # Floats are refused even when whole: a float cell index is a unit or type bug upstream.
        if arr.dtype == bool or not np.issubdtype(arr.dtype, np.integer):
            raise TypeError(f'cell indices must be integers, got {cell!r}')
        bad = (arr < 0) | (arr >= self.n)
        if np.any(bad):
            raise ValueError(f'cell index out of range [0, {self.n}): {arr[bad].ravel()[:5]}')
        return arr.astype(np.int64)

    def row_col(self, cell):
        """(row, col) of a cell index (scalars or arrays)."""
        return np.divmod(self._check_cells(cell), self.width)

    def cell_index(self, row, col):
        """Cell index of (row, col) (scalars or arrays)."""
        row, col = np.asarray(row), np.asarray(col)
        if np.any((row < 0) | (row >= self.height) | (col < 0) | (col >= self.width)):
            raise ValueError(f'(row, col) outside the {self.height} x {self.width} grid')
        out = row * self.width + col
        return int(out) if out.ndim == 0 else out.astype(np.int64)

    def centre(self, cell):
        """Centre [x, y] of a cell: shape (2,) for a scalar cell, (..., 2) for an array."""
        return self._centres(self._check_cells(cell))

    def cell_of(self, x, y):
        """Nearest cell of ENU points (x, y) in metres (scalars or arrays).

        Points on the map's outer edge belong to the border cell; points outside the map
        (or NaN) raise ValueError rather than being clamped: a position off the map is a bug
        or a lost vehicle, not a sensing cell.
        """
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        x, y = np.broadcast_arrays(x, y)
        x0, x1, y0, y1 = self.extent
        # Tolerance absorbs round-off of centres computed by others (e.g. 500.0000000001).
        tol = 1e-9 * self.resolution * max(self.width, self.height)
        inside = (x >= x0 - tol) & (x <= x1 + tol) & (y >= y0 - tol) & (y <= y1 + tol)
        if not np.all(inside):
            bad = np.flatnonzero(~inside.ravel())
            px, py = x.ravel()[bad[0]], y.ravel()[bad[0]]
            raise ValueError(f'{bad.size} point(s) outside the map x[{x0}, {x1}] y[{y0}, {y1}] m, '
                             f'first ({px}, {py})')
        col = np.clip(np.floor((x - x0) / self.resolution), 0, self.width - 1).astype(np.int64)
        row = np.clip(np.floor((y - y0) / self.resolution), 0, self.height - 1).astype(np.int64)
        out = row * self.width + col
        return int(out) if out.ndim == 0 else out

    def distance(self, cell_a, cell_b):
        """Euclidean distance in metres between cell centres (broadcasts; paper eq. 3 cost)."""
        d = self.centre(cell_a) - self.centre(cell_b)
        out = np.hypot(d[..., 0], d[..., 1])
        return float(out) if out.ndim == 0 else out

    def distances_from(self, cell) -> np.ndarray:
        """(n,) distances from one cell's centre to every cell centre (or (k, n) for k cells)."""
        c = self.centre(cell)
        d = self.coords - c[..., None, :]
        return np.hypot(d[..., 0], d[..., 1])
