"""smog_drone_sim.geo: WGS-84 tangent plane and ENU/NED against published values."""
import math

import numpy as np
import pytest

from smog_drone_sim.geo import (
    A,
    Geodetic,
    ecef_to_geodetic,
    enu_to_geodetic,
    enu_to_ned,
    geodetic_to_ecef,
    geodetic_to_enu,
    ned_to_enu,
)

CMAC = Geodetic(-35.363261, 149.165230, 584.0)


def test_ecef_of_the_axes_is_the_ellipsoid():
    assert geodetic_to_ecef(0.0, 0.0, 0.0) == pytest.approx((A, 0.0, 0.0), abs=1e-9)
    # Semi-minor axis b = a (1 - f) = 6356752.314245 m (WGS-84).
    assert geodetic_to_ecef(90.0, 0.0, 0.0) == pytest.approx((0.0, 0.0, 6356752.314245),
                                                             abs=1e-6)
    assert geodetic_to_ecef(0.0, 90.0, 100.0) == pytest.approx((0.0, A + 100.0, 0.0), abs=1e-6)


def test_published_enu_pair():
    # MATLAB geodetic2enu / Octave mapping package reference: a point ~1 km above a
    # nearby origin in Ontario.
    enu = geodetic_to_enu((42.0, -82.0, 200.0), 42.002582, -81.997752, 1139.7)
    assert enu == pytest.approx((186.28, 286.84, 939.69), abs=0.01)


@pytest.mark.parametrize('lat, km', [(0.0, 110.574), (45.0, 111.132), (89.5, 111.694)])
def test_one_degree_of_latitude(lat, km):
    # Published lengths of 1 degree of latitude on WGS-84; the ENU chord is ~1.4 m shorter
    # than the meridian arc, well inside the tolerance.
    lo, hi = min(lat - 0.5, 89.0), min(lat + 0.5, 90.0)
    e, n, u = geodetic_to_enu((lat, 10.0, 0.0), [lo, hi], 10.0, 0.0)
    chord = math.dist((e[0], n[0], u[0]), (e[1], n[1], u[1]))
    assert chord == pytest.approx(km * 1000.0, abs=5.0)


def test_one_degree_of_longitude_at_the_equator():
    e, n, u = geodetic_to_enu((0.0, 0.0, 0.0), 0.0, 1.0, 0.0)
    # Equatorial arc of 1 degree: 111319.49 m; chord = 2 a sin(0.5 deg).
    assert math.hypot(e, u) == pytest.approx(2 * A * math.sin(math.radians(0.5)), abs=1e-6)
    assert n == pytest.approx(0.0, abs=1e-6)


def test_enu_axes_point_east_north_up():
    e, n, u = geodetic_to_enu(CMAC, CMAC.lat + 1e-4, CMAC.lon, CMAC.alt)
    assert n > 11.0 and abs(e) < 1e-6 and abs(u) < 1e-3
    e, n, u = geodetic_to_enu(CMAC, CMAC.lat, CMAC.lon + 1e-4, CMAC.alt)
    assert e > 9.0 and abs(n) < 1e-3 and abs(u) < 1e-3
    assert geodetic_to_enu(CMAC, CMAC.lat, CMAC.lon, CMAC.alt + 10.0) == pytest.approx(
        (0.0, 0.0, 10.0), abs=1e-6)


@pytest.mark.parametrize('origin', [CMAC, Geodetic(51.4779, -0.0015, 45.0),
                                    Geodetic(0.0, 179.9995, 0.0), Geodetic(89.99, 0.0, 3000.0)])
def test_round_trips_close_to_a_micrometre_over_a_km(origin):
    rng = np.random.default_rng(7)
    enu = rng.uniform([-1000.0, -1000.0, -50.0], [1000.0, 1000.0, 500.0], size=(200, 3)).T
    lat, lon, alt = enu_to_geodetic(origin, *enu)
    back = np.array(geodetic_to_enu(origin, lat, lon, alt))
    assert np.max(np.abs(back - enu)) < 1e-6
    x, y, z = geodetic_to_ecef(lat, lon, alt)
    lat2, lon2, alt2 = ecef_to_geodetic(x, y, z)
    assert np.max(np.abs(lat2 - lat)) < 1e-12 and np.max(np.abs(alt2 - alt)) < 1e-6
    # Longitudes may wrap at the antimeridian: compare on the circle.
    assert np.max(np.abs(np.angle(np.exp(1j * np.radians(lon2 - lon))))) < 1e-12


def test_scalars_stay_scalars():
    lat, lon, alt = enu_to_geodetic(CMAC, 100.0, 200.0, 10.0)
    assert all(isinstance(v, float) for v in (lat, lon, alt))
    assert all(isinstance(v, float) for v in geodetic_to_enu(CMAC, lat, lon, alt))


def test_enu_ned_swap():
    assert enu_to_ned(1.0, 2.0, 3.0) == (2.0, 1.0, -3.0)
    assert ned_to_enu(2.0, 1.0, -3.0) == (1.0, 2.0, 3.0)
    pts = np.arange(12.0).reshape(3, 4)
    assert np.array_equal(np.array(ned_to_enu(*enu_to_ned(*pts))), pts)
