"""Frames: ENU <-> NED, and a local ENU tangent plane <-> WGS-84 geodetic coordinates.

The project's `map` frame is ENU (x east, y north, z up, metres). MAVLink local frames are
NED (x north, y east, z down) and its global frames are WGS-84 latitude / longitude.

geodetic <-> ENU goes through Earth-centred Earth-fixed (ECEF) coordinates on the WGS-84
ellipsoid, the exact local-tangent-plane definition (as MATLAB's geodetic2enu or pymap3d):
no flat-earth approximation, so it is exact at any distance, not only over the map. The
ECEF -> geodetic step iterates to below 1e-12 rad (well under 1e-5 m) for points within
~100 km of the surface; round trips therefore close to ~1e-8 m over kilometres.

`alt` is height above the ellipsoid in principle. MAVLink altitudes are AMSL; as long as
the origin and the points use the same datum the difference (the geoid undulation, nearly
constant over a few km) cancels in `u`.

All functions take scalars or numpy arrays (broadcast together) and return floats or arrays.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ['A', 'E2', 'F', 'Geodetic', 'ecef_to_geodetic', 'enu_to_geodetic', 'enu_to_ned',
           'geodetic_to_ecef', 'geodetic_to_enu', 'ned_to_enu']

# WGS-84 defining constants (NIMA TR8350.2): semi-major axis and flattening.
A = 6378137.0
F = 1.0 / 298.257223563
E2 = F * (2.0 - F)


class Geodetic(NamedTuple):
    """A WGS-84 point: latitude and longitude in degrees, altitude in metres."""

    lat: float
    lon: float
    alt: float = 0.0


def _out(*arrays):
    return tuple(float(a) if np.ndim(a) == 0 else a for a in arrays)


def geodetic_to_ecef(lat, lon, alt=0.0):
    """(x, y, z) ECEF metres of WGS-84 (lat, lon) degrees and altitude metres."""
    phi, lam = np.radians(lat), np.radians(lon)
    sin_phi = np.sin(phi)
    n = A / np.sqrt(1.0 - E2 * sin_phi ** 2)  # prime-vertical radius of curvature
    alt = np.asarray(alt, dtype=np.float64)
    return _out((n + alt) * np.cos(phi) * np.cos(lam),
                (n + alt) * np.cos(phi) * np.sin(lam),
                (n * (1.0 - E2) + alt) * sin_phi)


def ecef_to_geodetic(x, y, z):
    """(lat, lon, alt) of ECEF metres: degrees, degrees, metres above the ellipsoid."""
    x, y, z = np.broadcast_arrays(*(np.asarray(v, dtype=np.float64) for v in (x, y, z)))
    p = np.hypot(x, y)
    phi = np.arctan2(z, p * (1.0 - E2))
    # Fixed-point iteration on latitude; the contraction factor is ~E2, so each pass gains
    # about 2.5 digits: 8 passes reach machine precision from this starting point.
    for _ in range(8):
        sin_phi = np.sin(phi)
        n = A / np.sqrt(1.0 - E2 * sin_phi ** 2)
        phi = np.arctan2(z + E2 * n * sin_phi, p)
    sin_phi, cos_phi = np.sin(phi), np.cos(phi)
    n = A / np.sqrt(1.0 - E2 * sin_phi ** 2)
    # This form of the height stays well conditioned at the poles (p / cos(phi) does not).
    alt = p * cos_phi + z * sin_phi - n * (1.0 - E2 * sin_phi ** 2)
    return _out(np.degrees(phi), np.degrees(np.arctan2(y, x)), alt)


def _rotation(origin: Geodetic):
    phi, lam = np.radians(origin[0]), np.radians(origin[1])
    sp, cp, sl, cl = np.sin(phi), np.cos(phi), np.sin(lam), np.cos(lam)
    # Rows: east, north, up unit vectors expressed in ECEF.
    return np.array([[-sl, cl, 0.0],
                     [-sp * cl, -sp * sl, cp],
                     [cp * cl, cp * sl, sp]])


def geodetic_to_enu(origin, lat, lon, alt=0.0):
    """(e, n, u) metres of geodetic points in the tangent plane at `origin` (lat, lon, alt)."""
    origin = Geodetic(*origin)
    x0, y0, z0 = geodetic_to_ecef(*origin)
    x, y, z = geodetic_to_ecef(lat, lon, alt)
    d = np.stack(np.broadcast_arrays(np.asarray(x) - x0, np.asarray(y) - y0,
                                     np.asarray(z) - z0))
    e, n, u = np.tensordot(_rotation(origin), d, axes=1)
    return _out(e, n, u)


def enu_to_geodetic(origin, e, n, u=0.0):
    """(lat, lon, alt) of points (e, n, u) metres in the tangent plane at `origin`."""
    origin = Geodetic(*origin)
    x0, y0, z0 = geodetic_to_ecef(*origin)
    v = np.stack(np.broadcast_arrays(*(np.asarray(c, dtype=np.float64) for c in (e, n, u))))
    dx, dy, dz = np.tensordot(_rotation(origin).T, v, axes=1)
    return ecef_to_geodetic(x0 + dx, y0 + dy, z0 + dz)


def enu_to_ned(e, n, u):
    """ENU (x east, y north, z up) -> NED (x north, y east, z down)."""
    return _out(np.asarray(n, dtype=np.float64), np.asarray(e, dtype=np.float64),
                -np.asarray(u, dtype=np.float64))


def ned_to_enu(n, e, d):
    """NED (x north, y east, z down) -> ENU (x east, y north, z up)."""
    return _out(np.asarray(e, dtype=np.float64), np.asarray(n, dtype=np.float64),
                -np.asarray(d, dtype=np.float64))
