"""Geo-referenced outputs of a mission: analysis.tif, variance.tif and tracks.geojson.

    origin = parse_origin([-35.363261, 149.16523, 584.0])       # the mission's map_origin
    write_outputs(out, grid, origin, episode, x_a, variance, tracks, readings)

The map frame is ENU metres east/north of the mission's ``map_origin`` (lat, lon, alt): the
geodetic point of ENU (0, 0, 0), which the MAVLink bridges fly by (smog_drone_sim.geo, whose
exact tangent-plane conversion is the reference here). Cell centres are Grid.centre(), ENU
metres; with the usual Grid.origin (0, 0), map_origin is the map's south-west corner.

GeoTIFFs (rasterio, GDAL's GTiff driver): one float32 band, no nodata, rows north to south
(the grid's rows flipped), pixel (row r, col c) the cell (height - 1 - r) * width + c, with
an affine transform in which each pixel's centre is its cell centre, and the CRS

    +proj=tmerc +lat_0=LAT +lon_0=LON +k=K +x_0=0 +y_0=0 +datum=WGS84 +units=m

a Transverse Mercator centred at map_origin on WGS-84. Why this CRS: the grid is a local
tangent plane at map_origin, and a TM centred there is conformal with true scale along its
central meridian, so near the origin its x/y are ENU east/north to third order in the
distance (about 1 mm at 5 km). K is not 1: the tangent plane lies at the origin's altitude,
where metres are longer than on the ellipsoid by 1 + alt / R (R the Gaussian radius sqrt(M N)
at LAT), 9 cm per km at the default origin's 584 m; K = 1 + alt / R (the surveyors'
"ground" scale of a low-distortion projection) puts that back, so that the transform can be
the grid's own metres (pixel size = resolution) and each pixel centre maps to the cell
centre's true lon/lat (to about 1e-8 degrees over 5 km). The altitude difference between
M and N is left (0.2 mm per km at 584 m). A UTM zone would not do: its x/y are turned
against ENU (grid convergence) and scaled (0.9996 and more), so the map's cells would not be
its pixels.

tracks.geojson (RFC 7946: WGS-84, [lon, lat] order, no 'crs' member): a FeatureCollection
with a LineString per drone (the cells it sensed, in order, their centres converted with
geo.enu_to_geodetic at map_origin, u = 0: the map's plane; a drone that sensed one cell only
gets that position twice, the two positions a LineString needs; none: a null geometry), then
a Point per reading (properties drone, episode, step, cell, ppm). Its foreign member 'smog'
names the map_origin and the grid.

Every file is written whole or not at all (smog_common.atomic.write_atomic). rasterio is
imported when a GeoTIFF is written, not with this module; no rclpy.
"""
from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Optional

import numpy as np

from smog_common import topics
from smog_common.atomic import write_atomic
from smog_common.grid import Grid
from smog_drone_sim.geo import E2, A, Geodetic, enu_to_geodetic

__all__ = ['FILES', 'Reading', 'lonlat', 'parse_origin', 'pixel_transform', 'proj4',
           'readings', 'scale_factor', 'tracks_geojson', 'write_geotiff', 'write_outputs']

# The outputs (summary['georeference']['files']).
FILES = {'analysis_tif': 'analysis.tif', 'variance_tif': 'variance.tif',
         'tracks': 'tracks.geojson'}
DIGITS = 9          # GeoJSON degrees: 1e-9 degree is 0.1 mm


@dataclass(frozen=True)
class Reading:
    """One drone's sensing of a slot, as the assimilator took it."""

    drone: str
    episode: int
    step: int
    cell: int
    ppm: float


def parse_origin(value) -> Geodetic:
    """map_origin as (lat, lon, alt): from three numbers, or text 'LAT,LON,ALT' / '[LAT, LON,
    ALT]' (a launch argument). ValueError for anything else (the bridges' [0.0], 'no origin:
    from the home', included)."""
    if isinstance(value, str):
        value = [v for v in value.replace(' ', '').strip('[]').split(',') if v]
    try:
        lat, lon, alt = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f'map_origin must be [lat, lon, alt], got {value!r}') from None
    if not (math.isfinite(lat) and math.isfinite(lon) and math.isfinite(alt)
            and abs(lat) <= 90 and abs(lon) <= 180):
        raise ValueError(f'map_origin needs finite latitude in [-90, 90], longitude in '
                         f'[-180, 180] degrees and altitude, got {list(value)!r}')
    return Geodetic(lat, lon, alt)


def scale_factor(origin) -> float:
    """k_0 of the CRS: 1 + alt / R, R = sqrt(M N) the Gaussian radius at the origin's lat."""
    lat, _, alt = Geodetic(*origin)
    s = 1.0 - E2 * math.sin(math.radians(lat)) ** 2
    m, n = A * (1.0 - E2) / s ** 1.5, A / math.sqrt(s)
    return 1.0 + alt / math.sqrt(m * n)


def proj4(origin) -> str:
    """The CRS of the GeoTIFFs, a PROJ string (see the module's docstring)."""
    lat, lon, _ = Geodetic(*origin)
    return (f'+proj=tmerc +lat_0={float(lat)!r} +lon_0={float(lon)!r} '
            f'+k={scale_factor(origin)!r} +x_0=0 +y_0=0 +datum=WGS84 +units=m +no_defs')


def local_crs(origin):
    """proj4(origin) as a rasterio CRS."""
    from rasterio.crs import CRS
    return CRS.from_proj4(proj4(origin))


def pixel_transform(grid: Grid):
    """The affine pixel -> projected metres of a grid's GeoTIFF: its north-west corner, cells
    of grid.resolution, rows southward."""
    from rasterio.transform import Affine
    x0, _, _, y1 = grid.extent
    return Affine(grid.resolution, 0.0, x0, 0.0, -grid.resolution, y1)


def write_geotiff(path, grid: Grid, values, origin, description: str, unit: str,
                  quantity: str, tags: Optional[Mapping[str, str]] = None) -> None:
    """One map (grid.n values in cell order) as a one-band float32 GeoTIFF at ``path``."""
    from rasterio.io import MemoryFile
    values = np.asarray(values, dtype=np.float64).reshape(-1)
    if values.size != grid.n:
        raise ValueError(f'{values.size} values for the {grid.width} x {grid.height} grid')
    band = np.ascontiguousarray(values.reshape(grid.shape)[::-1], dtype=np.float32)
    lat, lon, alt = Geodetic(*origin)
    with MemoryFile() as memory:
        with memory.open(driver='GTiff', width=grid.width, height=grid.height, count=1,
                         dtype='float32', crs=local_crs(origin),
                         transform=pixel_transform(grid), nodata=None) as dst:
            dst.write(band, 1)
            dst.set_band_description(1, description)
            dst.set_band_unit(1, unit)
            dst.update_tags(1, units=unit, quantity=quantity)
            dst.update_tags(units=unit, quantity=quantity,
                            map_origin=f'{lat!r} {lon!r} {alt!r}',
                            map_origin_meaning='lat lon (degrees, WGS-84) alt (m) of ENU (0, 0, '
                                               '0): the map frame origin',
                            grid=f'{grid.width} x {grid.height} cells of {grid.resolution!r} '
                                 f'm, ENU origin {grid.origin[0]!r} {grid.origin[1]!r} m',
                            **(tags or {}))
        data = memory.read()
    write_atomic(path, data)


def lonlat(grid: Grid, origin, cells: Sequence[int]) -> list[list[float]]:
    """[[lon, lat], ...] of cell centres (geo.enu_to_geodetic at origin, u = 0)."""
    if not len(cells):
        return []
    xy = grid.centre(np.asarray(cells, dtype=np.int64))
    lat, lon, _ = enu_to_geodetic(Geodetic(*origin), xy[:, 0], xy[:, 1], 0.0)
    return [[round(float(a), DIGITS), round(float(b), DIGITS)]
            for a, b in zip(np.atleast_1d(lon), np.atleast_1d(lat))]


def tracks_geojson(grid: Grid, origin, episode: int, tracks: Mapping[str, Sequence[int]],
                   sensed: Iterable[Reading]) -> dict:
    """The FeatureCollection of tracks.geojson: a track per drone (tracks: drone -> its
    cells in order), a Point per reading."""
    lat, lon, alt = Geodetic(*origin)
    features = []
    for drone, cells in tracks.items():
        line = lonlat(grid, origin, [int(c) for c in cells])
        geometry = (None if not line else
                    {'type': 'LineString', 'coordinates': line if len(line) > 1 else line * 2})
        features.append({'type': 'Feature', 'geometry': geometry, 'properties': {
            'kind': 'track', 'drone': drone, 'episode': int(episode),
            'cells': [int(c) for c in cells]}})
    for r in sensed:
        (point,) = lonlat(grid, origin, [r.cell])
        features.append({'type': 'Feature', 'geometry': {'type': 'Point', 'coordinates': point},
                         'properties': {'kind': 'reading', 'drone': r.drone,
                                        'episode': int(r.episode), 'step': int(r.step),
                                        'cell': int(r.cell), 'ppm': float(r.ppm)}})
    return {'type': 'FeatureCollection', 'features': features,
            'smog': {'map_origin': {'lat': lat, 'lon': lon, 'alt_m': alt},
                     'grid': {'width': grid.width, 'height': grid.height,
                              'resolution_m': grid.resolution, 'origin_m': list(grid.origin)},
                     'episode': int(episode)}}


def write_outputs(out, grid: Grid, origin, episode: int, analysis, variance,
                  tracks: Mapping[str, Sequence[int]], sensed: Iterable[Reading]) -> dict:
    """analysis.tif, variance.tif and tracks.geojson in ``out``; FILES (key -> name)."""
    os.makedirs(out, exist_ok=True)
    tags = {'episode': str(int(episode))}
    write_geotiff(os.path.join(out, FILES['analysis_tif']), grid, analysis, origin,
                  'analysis ppm', 'ppm', 'concentration', tags)
    write_geotiff(os.path.join(out, FILES['variance_tif']), grid, variance, origin,
                  'posterior variance ppm^2', 'ppm^2', 'variance', tags)
    collection = tracks_geojson(grid, origin, episode, tracks, sensed)
    write_atomic(os.path.join(out, FILES['tracks']), json.dumps(collection, indent=1) + '\n')
    return dict(FILES)


# ------------------------------------------------------------------------------ readings

def readings(messages: Iterable[tuple[str, object]], ep, grid: Grid) -> list[Reading]:
    """The readings of one episode (report.RecordedEpisode) among a recording's (topic,
    message) pairs (report.RecordingContents.messages): the drones' observations that agree
    with the accepted states, as the assimilator took them. A reading of slot t is kept when
    the state of slot t has its drone active in the reading's cell, and (t > 0) not in that
    cell before (the assimilator takes no reading at the cell a drone was already in: a drone
    that missed the slot stays there); the first such copy per (step, drone), in file order.
    Landings (no reading), messages not decoded or not proven (report.Unproven) and a drone's
    message on another's topic are left out. In step, then drone order."""
    index = {d: i for i, d in enumerate(ep.ids or ())}
    kept = {}
    for topic, m in messages:
        parts = topic.split('/')
        if len(parts) != 3 or parts[2] != topics.OBSERVATION:
            continue
        try:
            drone, step, cell = m.drone_id, int(m.step), int(m.cell)
            episode, ppm, landed = int(m.episode), float(m.ppm), bool(m.landed)
        except (AttributeError, TypeError, ValueError, OverflowError):
            continue        # None (undecodable), report.Unproven
        if (landed or episode != ep.episode or drone != parts[1] or drone not in index
                or (step, drone) in kept or not math.isfinite(ppm) or not 0 <= cell < grid.n):
            continue
        state, i = ep.states.get(step), index[drone]
        if state is None or not state.active[i] or _cell(grid, state, i) != cell:
            continue
        before = ep.states.get(step - 1)
        if step > 0 and before is not None and _cell(grid, before, i) == cell:
            continue
        kept[(step, drone)] = Reading(drone, episode, step, cell, ppm)
    return [kept[k] for k in sorted(kept, key=lambda k: (k[0], index[k[1]]))]


def _cell(grid: Grid, state, i: int) -> int:
    p = state.positions[i]
    return grid.cell_of(p.x, p.y)
