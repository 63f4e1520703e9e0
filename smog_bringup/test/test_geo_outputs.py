"""Tests of the geo-referenced outputs (smog_bringup.geo_outputs): analysis.tif and
variance.tif read back with rasterio (values, CRS, every pixel centre's lon/lat against
smog_drone_sim.geo, the exact conversion the MAVLink bridges fly by), tracks.geojson (lon/lat
order, features), the readings taken from a recording, and the report path: `python -m
smog_bringup.replay` (replay.write_recording_report, the demo's own report) on test_report's
recording of a small mission, with and without a map_origin in it."""
import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest
import rasterio
from rasterio.crs import CRS
from rasterio.warp import transform

from smog_bringup import geo_outputs, replay, report
from smog_common.grid import Grid
from smog_drone_sim.geo import Geodetic, enu_to_geodetic, geodetic_to_enu
from smog_drone_sim.plume import Scenario, save_field


def _helpers():
    # test_report's synthetic mission and recorder (importlib mode: not importable by name).
    spec = importlib.util.spec_from_file_location(
        'smog_bringup_test_report_helpers', Path(__file__).with_name('test_report.py'))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


R = _helpers()
recorded = R.recorded        # its fixture: two episodes, as the demo records them

CMAC = Geodetic(-35.363261, 149.16523, 584.0)    # the launch file's default map_origin
ZURICH = Geodetic(47.3977, 8.5456, 1500.0)
DEG = 1e-7                                       # about 1 cm
CASES = [(Grid(10, 10, 50.0), CMAC), (Grid(7, 4, 12.5, origin=(-30.0, 20.0)), ZURICH)]


def _maps(grid):
    analysis = 0.25 + 1.5 * np.arange(grid.n)                # distinct per cell
    return analysis, 100.0 / (1.0 + np.arange(grid.n)[::-1])


def _lonlat(origin, x, y):
    lat, lon, _ = enu_to_geodetic(origin, np.asarray(x, float), np.asarray(y, float), 0.0)
    return np.asarray(lon), np.asarray(lat)


def _write(tmp_path, grid, origin, tracks=None, sensed=()):
    analysis, variance = _maps(grid)
    files = geo_outputs.write_outputs(tmp_path, grid, origin, 3, analysis, variance,
                                      tracks or {}, sensed)
    return {k: tmp_path / name for k, name in files.items()}


@pytest.mark.parametrize('grid, origin', CASES)
def test_the_geotiffs_are_the_maps_on_the_earth(tmp_path, grid, origin):
    paths = _write(tmp_path, grid, origin)
    for key, values, description, unit in (
            ('analysis_tif', _maps(grid)[0], 'analysis ppm', 'ppm'),
            ('variance_tif', _maps(grid)[1], 'posterior variance ppm^2', 'ppm^2')):
        with rasterio.open(paths[key]) as d:
            assert (d.driver, d.count, d.dtypes, d.nodata) == ('GTiff', 1, ('float32',), None)
            assert (d.width, d.height) == (grid.width, grid.height)
            assert d.descriptions == (description,) and d.units == (unit,)
            assert d.tags()['units'] == unit and d.tags(1)['units'] == unit
            assert d.tags()['episode'] == '3'
            band = d.read(1)
            # Row 0 of the file is the north: the grid's rows flipped.
            np.testing.assert_array_equal(
                band, values.reshape(grid.shape)[::-1].astype(np.float32))
            # The CRS: a Transverse Mercator centred at the origin, on WGS-84.
            crs = d.crs.to_dict()
            assert (crs['proj'], crs['datum'], crs['units']) == ('tmerc', 'WGS84', 'm')
            assert (crs['lat_0'], crs['lon_0'], crs['x_0'], crs['y_0']) == (
                pytest.approx(origin.lat, abs=1e-12), pytest.approx(origin.lon, abs=1e-12),
                0, 0)
            assert crs['k'] == pytest.approx(geo_outputs.scale_factor(origin), abs=1e-13)
            assert d.crs == geo_outputs.local_crs(origin)
            assert d.res == (grid.resolution, grid.resolution)
            # Every pixel's centre is its cell centre, in metres and on the earth.
            rows, cols = np.divmod(np.arange(grid.n), grid.width)
            x, y = d.xy(grid.height - 1 - rows, cols)
            np.testing.assert_allclose(np.stack([x, y], -1), grid.coords, atol=1e-9)
            lon, lat = transform(d.crs, 'EPSG:4326', x, y)
            want_lon, want_lat = _lonlat(origin, *grid.coords.T)
            np.testing.assert_allclose(lon, want_lon, rtol=0, atol=DEG)
            np.testing.assert_allclose(lat, want_lat, rtol=0, atol=DEG)
            # And band values sit where their cells are: cell k is at its lon/lat.
            for cell in (0, grid.width - 1, grid.n - grid.width, grid.n - 1, grid.n // 2):
                lo, la = _lonlat(origin, *grid.centre(cell))
                px, py = transform('EPSG:4326', d.crs, [float(lo)], [float(la)])
                r, c = d.index(px[0], py[0])
                assert band[r, c] == np.float32(values[cell])


@pytest.mark.parametrize('origin', [CMAC, ZURICH, Geodetic(0.0, 0.0, 0.0)])
def test_the_crs_metres_are_enu_metres_over_kilometres(origin):
    # The CRS claim of the module's docstring, beyond any map: to ~1e-8 degree at 5 km.
    e = np.array([0.0, 1000.0, -3000.0, 2500.0, 4000.0, -500.0])
    n = np.array([0.0, 0.0, 2000.0, -2500.0, 3000.0, 5000.0])
    lon, lat = transform(geo_outputs.local_crs(origin), 'EPSG:4326', e, n)
    want_lon, want_lat = _lonlat(origin, e, n)
    np.testing.assert_allclose(lon, want_lon, rtol=0, atol=DEG / 2)
    np.testing.assert_allclose(lat, want_lat, rtol=0, atol=DEG / 2)
    # Back to ENU metres: millimetres.
    x, y = transform('EPSG:4326', geo_outputs.local_crs(origin), want_lon, want_lat)
    np.testing.assert_allclose(np.stack([x, y]), np.stack([e, n]), rtol=0, atol=3e-3)
    # Without the altitude's scale, not so: 9 cm per km at 584 m.
    if origin.alt > 500:
        flat = CRS.from_proj4(geo_outputs.proj4(origin).replace(
            f'+k={geo_outputs.scale_factor(origin)!r}', '+k=1'))
        lon1, _ = transform(flat, 'EPSG:4326', [1000.0], [0.0])
        assert abs(lon1[0] - want_lon[1]) > 5 * DEG


@pytest.mark.parametrize('grid, origin', CASES)
def test_the_tracks_are_lon_lat_on_the_earth(tmp_path, grid, origin):
    last = grid.n - 1
    tracks = {'drone_0': [0, 1, grid.width + 1, last], 'drone_1': [last - 1], 'drone_2': []}
    sensed = [geo_outputs.Reading('drone_0', 3, t, c, 10.0 + t) for t, c in
              enumerate(tracks['drone_0'])] + [geo_outputs.Reading('drone_1', 3, 0, last - 1,
                                                                   2.5)]
    collection = json.loads(_write(tmp_path, grid, origin, tracks, sensed)['tracks']
                            .read_text())
    assert collection['type'] == 'FeatureCollection' and 'crs' not in collection
    features = collection['features']
    assert len(features) == len(tracks) + len(sensed)
    lines, points = features[:3], features[3:]
    assert [f['properties']['drone'] for f in lines] == list(tracks)
    for f, cells in zip(lines[:2], tracks.values()):
        assert f['type'] == 'Feature' and f['geometry']['type'] == 'LineString'
        assert f['properties'] == {'kind': 'track', 'drone': f['properties']['drone'],
                                   'episode': 3, 'cells': cells}
        coords = np.array(f['geometry']['coordinates'])
        want = np.stack(_lonlat(origin, *grid.centre(np.array(cells)).T), -1)
        if len(cells) == 1:                      # a LineString needs two positions
            want = np.vstack([want, want])
        assert coords.shape == want.shape
        np.testing.assert_allclose(coords, want, rtol=0, atol=DEG)
        # [lon, lat]: the longitude first.
        assert abs(coords[0, 0] - origin.lon) < 0.1 and abs(coords[0, 1] - origin.lat) < 0.1
    assert lines[2]['geometry'] is None
    for f, r in zip(points, sensed):
        assert f['geometry']['type'] == 'Point'
        assert f['properties'] == {'kind': 'reading', 'drone': r.drone, 'episode': 3,
                                   'step': r.step, 'cell': r.cell, 'ppm': r.ppm}
        np.testing.assert_allclose(f['geometry']['coordinates'],
                                   np.ravel(_lonlat(origin, *grid.centre(r.cell))), atol=DEG)
        # Back to the map frame: within a millimetre of the cell centre.
        lon, lat = f['geometry']['coordinates']
        e, n, _ = geodetic_to_enu(origin, lat, lon, origin.alt)
        np.testing.assert_allclose([e, n], grid.centre(r.cell), atol=1e-3)
    assert collection['smog']['map_origin'] == {'lat': origin.lat, 'lon': origin.lon,
                                                'alt_m': origin.alt}


def test_the_outputs_are_the_same_bytes_and_whole(tmp_path):
    grid, origin = CASES[1]
    a = _write(tmp_path / 'a', grid, origin, {'drone_0': [0, 1]})
    b = _write(tmp_path / 'b', grid, origin, {'drone_0': [0, 1]})
    for key in geo_outputs.FILES:
        assert a[key].read_bytes() == b[key].read_bytes(), key
    assert sorted(p.name for p in (tmp_path / 'a').iterdir()) == sorted(
        geo_outputs.FILES.values())                             # no temporary file left


@pytest.mark.parametrize('value', [[0.0], [1.0, 2.0], 'x,y,z', [95.0, 0.0, 0.0],
                                   [0.0, 181.0, 0.0], [0.0, math.nan, 0.0], None])
def test_a_map_origin_is_three_numbers(value):
    with pytest.raises(ValueError, match='map_origin'):
        geo_outputs.parse_origin(value)


def test_a_map_origin_is_read_as_the_launch_file_gives_it():
    from smog_bringup.launch_main import map_origin
    assert geo_outputs.parse_origin('[-35.363261, 149.16523, 584.0]') == CMAC
    assert map_origin({}) == CMAC                          # mission.launch.yaml's default
    assert map_origin({'map_origin': '[47.3977,8.5456,1500]'}) == ZURICH


def test_the_readings_are_those_the_states_took():
    messages = R._mission()
    drone_0, forged = messages[2][1], R._obs(0, 'drone_0', 1, 2, 90.0)
    extra = [
        ('/drone_0/observation', report.Unproven('unsigned')),  # not proven
        ('/drone_0/observation', None),                         # undecodable
        forged,                                                 # not where the state has it
        R._obs(0, 'drone_0', 1, 1, 90.0, topic='/drone_1/observation'),   # another's topic
        R._obs(0, 'drone_0', 2, 1, 90.0),      # lost in slot 2: a late reading where it was
        R._obs(1, 'drone_0', 0, 0, 100.0),     # another episode
        ('/drone_0/observation', R._with(R._obs(0, 'drone_0', 0, 0, 100.0)[1], ppm=7.0)),
    ]
    messages = messages[:3] + extra + messages[3:]
    recording = report.collect(messages, R.GRID, 1)
    got = geo_outputs.readings(messages, recording.episodes[0], R.GRID)
    assert got == [geo_outputs.Reading('drone_0', 0, 0, 0, drone_0.ppm),   # the first copy
                   geo_outputs.Reading('drone_1', 0, 0, 5, 3.0),
                   geo_outputs.Reading('drone_0', 0, 1, 1, 3.0),
                   geo_outputs.Reading('drone_1', 0, 1, 4, 3.0)]


def _recording(tmp_path, origin):
    """test_report's recording (its `recorded` fixture), with map_origin in MISSION."""
    field = save_field(tmp_path / 'field.npz', Scenario(R.GRID, R.TRUTH, 'synthetic'))
    params = {**R.PARAMS, 'scenario': str(field), 'seed': 4}
    mission = {k: v for k, v in R.MISSION.items() if k != 'scenario'} | {
        'episodes': 2, 'map_origin': list(origin)}
    return R._write(tmp_path / 'mission.mcap', R._mission(0) + R._mission(1)[1:],
                    [(replay.MISSION, replay.mission_record(mission, params))],
                    [(replay.RUN, replay.run_record(R.RUN_FACTS))])


def _replayed(capsys, path, out, origin, source):
    status = replay.main([str(path), '--out', str(out)])
    stdout, err = capsys.readouterr()
    assert status == 0, err
    summary = json.loads((out / 'summary.json').read_text())
    geo = summary['georeference']
    assert geo['map_origin'] == {'lat': origin.lat, 'lon': origin.lon, 'alt_m': origin.alt}
    assert geo['from'].startswith(source) and geo['crs'] == geo_outputs.proj4(origin)
    assert geo['episode'] == 1 and geo['files'] == geo_outputs.FILES
    for name in geo_outputs.FILES.values():
        assert f' {out / name}' in stdout                   # listed with the others
    # analysis.tif: the last episode's final analysis (maps.png's), at its place.
    with rasterio.open(out / 'analysis.tif') as d:
        np.testing.assert_array_equal(
            d.read(1), R.X_A[2].reshape(R.GRID.shape)[::-1].astype(np.float32))
        x, y = d.xy(1, 0)                                   # row 1 from the north: cell 0
        lon, lat = transform(d.crs, 'EPSG:4326', [x], [y])
        np.testing.assert_allclose(np.ravel([lon, lat]), np.ravel(_lonlat(origin, 5.0, 5.0)),
                                   rtol=0, atol=DEG)
    with rasterio.open(out / 'variance.tif') as d:
        np.testing.assert_array_equal(d.read(1), np.float32([[1, 2, 2], [0, 0, 1]]))
    tracks = json.loads((out / 'tracks.geojson').read_text())['features']
    ep = summary['episodes'][-1]
    assert [(f['geometry']['type'], f['properties']['drone'], f['properties']['cells'])
            for f in tracks[:2]] == [('LineString', d, c) for d, c in ep['cells_sensed'].items()]
    assert [(f['properties']['drone'], f['properties']['step'], f['properties']['cell'],
             f['properties']['episode']) for f in tracks[2:]] == [
        ('drone_0', 0, 0, 1), ('drone_1', 0, 5, 1), ('drone_0', 1, 1, 1), ('drone_1', 1, 4, 1)]
    for f in tracks[2:]:
        np.testing.assert_allclose(
            f['geometry']['coordinates'],
            np.ravel(_lonlat(origin, *R.GRID.centre(f['properties']['cell']))), atol=DEG)
    return summary


def test_a_replay_writes_the_geo_outputs_at_the_recorded_map_origin(tmp_path, capsys):
    path = _recording(tmp_path, ZURICH)
    _replayed(capsys, path, tmp_path / 'a', ZURICH, 'recording')
    # The same recording, the same bytes; a later report leaves none of them stale.
    _replayed(capsys, path, tmp_path / 'b', ZURICH, 'recording')
    for name in geo_outputs.FILES.values():
        assert (tmp_path / 'a' / name).read_bytes() == (tmp_path / 'b' / name).read_bytes()
    foreign = R._write(tmp_path / 'foreign.mcap', R._mission())
    assert replay.main([str(foreign), '--out', str(tmp_path / 'a')]) == 1
    assert sorted(p.name for p in (tmp_path / 'a').iterdir()) == ['summary.json']


def test_a_recording_without_a_map_origin_is_placed_at_the_launch_default(recorded, tmp_path,
                                                                         capsys):
    summary = _replayed(capsys, recorded(), tmp_path / 'out', CMAC,
                        "the launch file's default (the recording names none)")
    assert summary['files'] == {'recording': 'mission.mcap', 'summary': 'summary.json',
                                'maps': 'maps.png', 'convergence': 'convergence.png'}


# ------------------------------------------------------------ the mission's grid

def _on_grid(tmp_path, grid_params):
    """test_report's one-episode recording, with the grid parameters of the mission."""
    field = save_field(tmp_path / 'field.npz', Scenario(R.GRID, R.TRUTH, 'synthetic'))
    params = {**R.PARAMS, 'scenario': str(field), 'seed': 4, **grid_params}
    mission = {k: v for k, v in R.MISSION.items() if k != 'scenario'} | {
        'map_origin': [-35.36, 149.16, 584.0]}
    return R._write(tmp_path / 'mission.mcap', R._mission(0),
                    [(replay.MISSION, replay.mission_record(mission, params))],
                    [(replay.RUN, replay.run_record(R.RUN_FACTS))])


def test_the_report_is_made_on_the_missions_grid(tmp_path):
    grid = {'grid_width': R.GRID.width, 'grid_height': R.GRID.height,
            'resolution': R.GRID.resolution}
    summary = replay.write_recording_report(str(_on_grid(tmp_path, grid)), str(tmp_path / 'out'))
    assert summary['episodes'] and summary['georeference']['files']
    with rasterio.open(tmp_path / 'out' / 'analysis.tif') as tif:
        assert (tif.width, tif.height, tif.res) == (3, 2, (10.0, 10.0))


def test_a_recording_whose_field_is_not_on_its_grid_is_refused(tmp_path):
    path = _on_grid(tmp_path, {'grid_width': 10, 'grid_height': 10, 'resolution': 50.0})
    with pytest.raises(replay.ReplayError, match="on a grid of 3 x 2 cells of 10 m; the "
                       "mission's is 10 x 10 cells of 50 m"):
        replay.write_recording_report(str(path), str(tmp_path / 'out'))
