import json
import math
from pathlib import Path

import numpy as np
import pytest

from smog_common.grid import Grid
from smog_drone_sim.plume import (
    CSV_HEADER,
    PPM_PER_G_M3_PROPYLENE,
    Scenario,
    Source,
    Stability,
    Wind,
    fft07_surrogate,
    load_field,
    plume_concentration,
    plume_scenario,
    save_field,
)

EXAMPLE_CSV = Path(__file__).resolve().parents[1] / 'scenarios' / 'fft07_surrogate.csv'


# ------------------------------------------------------------------ plume physics

def test_centreline_value_matches_hand_formula():
    # Westerly 3 m/s, class D, receptor 200 m downwind on the centreline, H = z = 2 m.
    src = Source(0.0, 0.0, q=10.0, height=2.0)
    c = plume_concentration([[200.0, 0.0]], [src], Wind(3.0, 270.0), Stability('D'), 2.0)
    sy = 0.08 * 200 / math.sqrt(1 + 1e-4 * 200)
    sz = 0.06 * 200 / math.sqrt(1 + 1.5e-3 * 200)
    expected = 10.0 / (2 * math.pi * 3.0 * sy * sz) * (1 + math.exp(-0.5 * (4 / sz) ** 2))
    assert c[0] == pytest.approx(expected * PPM_PER_G_M3_PROPYLENE, rel=1e-12)


def test_ground_reflection_doubles_ground_level_release():
    # H = z = 0: the image source doubles the direct term.
    st = Stability(power_law=(0.1, 1.0, 0.05, 1.0))
    c = plume_concentration([[100.0, 0.0]], [Source(0, 0, 1.0, height=0.0)], Wind(1.0, 270.0),
                            st, receptor_height=0.0, ppm_per_g_m3=1.0)
    assert c[0] == pytest.approx(2 * 1.0 / (2 * math.pi * 1.0 * 10.0 * 5.0))


def test_wind_conventions_and_upwind_zero():
    src = [Source(250.0, 250.0, 5.0)]
    pts = np.array([[350.0, 250.0], [150.0, 250.0], [250.0, 350.0]])  # east, west, north
    westerly = plume_concentration(pts, src, Wind(2.0, 270.0), Stability('C'))
    towards_east = plume_concentration(pts, src, Wind(2.0, 90.0, 'towards'), Stability('C'))
    np.testing.assert_array_equal(westerly, towards_east)
    assert westerly[0] > 0 and westerly[1] == 0.0
    southerly = plume_concentration(pts, src, Wind(2.0, 180.0), Stability('C'))
    assert southerly[2] > 0 and southerly[0] < 1e-6 * southerly[2]


def test_linear_in_q_inverse_in_speed_symmetric_crosswind():
    g = Grid()
    st = Stability('B', sigma_y0=1.0, sigma_z0=1.0)
    one = plume_concentration(g.coords, [Source(20, 240, 1.0)], Wind(2.0, 270.0), st)
    assert plume_concentration(g.coords, [Source(20, 240, 3.0)], Wind(2.0, 270.0), st) == \
        pytest.approx(3 * one)
    assert plume_concentration(g.coords, [Source(20, 240, 1.0)], Wind(4.0, 270.0), st) == \
        pytest.approx(one / 2)
    two = plume_concentration(g.coords, [Source(20, 240, 1.0), Source(20, 240, 1.0)],
                              Wind(2.0, 270.0), st)
    np.testing.assert_allclose(two, 2 * one)
    sym = plume_concentration([[300, 240 + 30], [300, 240 - 30]], [Source(20, 240, 1.0)],
                              Wind(2.0, 270.0), st)
    assert sym[0] == pytest.approx(sym[1])


def test_more_unstable_spreads_more():
    a, f = Stability('A'), Stability('F')
    sya, sza = a.sigmas(300.0)
    syf, szf = f.sigmas(300.0)
    assert sya > syf and sza > szf
    assert Stability(sigma_y0=3.0, sigma_z0=4.0).sigmas(0.0) == (3.0, 4.0)


@pytest.mark.parametrize('make', [
    lambda: Wind(0.0, 270.0), lambda: Wind(2.0, 270.0, 'to'), lambda: Source(0, 0, -1.0),
    lambda: Source(math.nan, 0, 1.0), lambda: Stability('G'),
    lambda: Stability(power_law=(0.1, 1.0, 0.1)), lambda: Stability(sigma_y0=-1.0),
])
def test_parameter_validation(make):
    with pytest.raises((ValueError, TypeError)):
        make()


# ------------------------------------------------------------------ default scenario

def test_fft07_surrogate_matches_paper_description():
    sc = fft07_surrogate()
    s = sc.stats()
    assert sc.grid == Grid(10, 10, 50.0) and sc.truth.shape == (100,)
    assert len(sc.metadata['sources']) == 3
    assert all(src['height'] == 2.0 for src in sc.metadata['sources'])
    assert sc.metadata['receptor_height_m'] == 2.0
    # Paper V.A: 0-300 ppm, std 34 ppm; mean ~14 ppm (implied by Table II at alpha 0.1).
    assert s['min'] == 0.0
    assert 290.0 <= s['max'] <= 300.0
    assert s['std'] == pytest.approx(34.0, abs=0.5)
    assert s['mean'] == pytest.approx(14.0, abs=0.2)
    # The plume covers a good part of the map, not a handful of cells.
    assert 40 <= np.count_nonzero(sc.truth > 1.0) <= 70


def test_stats_follow_definitions():
    sc = fft07_surrogate()
    t = sc.truth
    s = sc.stats()
    assert s['mean'] == pytest.approx(t.sum() / t.size)
    assert s['std'] == pytest.approx(math.sqrt(((t - t.mean()) ** 2).sum() / t.size))
    assert (s['min'], s['max']) == (float(min(t)), float(max(t)))


def test_surrogate_is_deterministic_and_read_only():
    a, b = fft07_surrogate(), fft07_surrogate()
    np.testing.assert_array_equal(a.truth, b.truth)
    with pytest.raises(ValueError):
        a.truth[0] = 1.0


def test_scenario_validation():
    g = Grid(2, 2)
    with pytest.raises(ValueError, match='4 values'):
        Scenario(g, np.zeros(3))
    with pytest.raises(ValueError, match='>= 0'):
        Scenario(g, [0, 1, -1, 0])
    with pytest.raises(ValueError, match='finite'):
        Scenario(g, [0, 1, np.nan, 0])
    assert Scenario(g, [[1, 2], [3, 4]]).truth_2d[1, 0] == 3.0  # row 1 = north


# ------------------------------------------------------------------ files

def test_example_csv_is_the_default_scenario():
    sc = load_field(EXAMPLE_CSV)
    ref = fft07_surrogate()
    assert sc.grid == ref.grid and sc.name == ref.name
    np.testing.assert_array_equal(sc.truth, ref.truth)
    assert sc.metadata['sources'] == ref.metadata['sources']


@pytest.mark.parametrize('suffix', ['.csv', '.npz'])
def test_round_trip_exact(tmp_path, suffix):
    g = Grid(7, 4, 25.0, (1000.0, -50.0))
    truth = np.random.default_rng(0).gamma(0.5, 20.0, g.n)
    truth[3] = 0.0
    sc = Scenario(g, truth, 'odd grid', {'trial': 28, 'nested': {'a': [1, 2]}})
    back = load_field(save_field(tmp_path / f'f{suffix}', sc))
    assert back.grid == g and back.name == 'odd grid'
    np.testing.assert_array_equal(back.truth, sc.truth)
    assert {k: v for k, v in back.metadata.items() if k != 'source_file'} == sc.metadata
    again = load_field(save_field(tmp_path / f'g{suffix}', back))
    np.testing.assert_array_equal(again.truth, sc.truth)


def _write(tmp_path, text, name='f.csv'):
    p = tmp_path / name
    p.write_text(text)
    return p


def _rows(points):
    return ''.join(f'{x},{y},{v}\n' for x, y, v in points)


GRID_2x3 = [(x, y, float(i)) for i, (y, x) in enumerate(
    [(y, x) for y in (10.0, 60.0, 110.0) for x in (0.0, 50.0)])]


def test_csv_any_order_comments_and_bom(tmp_path):
    rows = GRID_2x3[::-1]
    p = tmp_path / 'f.csv'
    p.write_bytes(('\ufeff# a comment\nx_m, y_m, ppm\n\n' + _rows(rows) + '# end\n').encode())
    sc = load_field(p)
    assert sc.grid == Grid(2, 3, 50.0, (-25.0, -15.0))
    np.testing.assert_array_equal(sc.truth, np.arange(6.0))
    assert sc.name == 'f'


def test_csv_tolerates_float_noise_within_tol(tmp_path):
    rows = [(x + 1e-7, y - 1e-7, v) for x, y, v in GRID_2x3]
    sc = load_field(_write(tmp_path, 'x_m,y_m,ppm\n' + _rows(rows)))
    assert (sc.grid.width, sc.grid.height) == (2, 3)


def _err(tmp_path, text, match):
    p = _write(tmp_path, text)
    with pytest.raises(ValueError, match=match) as e:
        load_field(p)
    assert str(p) in str(e.value)
    return str(e.value)


def test_csv_wrong_header(tmp_path):
    _err(tmp_path, 'x,y,ppm\n' + _rows(GRID_2x3), r'line 1: header must be exactly')
    _err(tmp_path, 'x_m,y_m,ppm,extra\n' + _rows(GRID_2x3), r'line 1: header')
    _err(tmp_path, '# only a comment\n', 'no header')


def test_csv_ragged_row(tmp_path):
    _err(tmp_path, 'x_m,y_m,ppm\n0,10,1\n50,10\n', r'line 3: expected 3 fields')
    _err(tmp_path, 'x_m,y_m,ppm\n0,10,1,4\n', r'line 2: expected 3 fields')


def test_csv_not_a_number(tmp_path):
    _err(tmp_path, 'x_m,y_m,ppm\n0,10,abc\n', r'line 2: not a number')


def test_csv_incomplete_grid(tmp_path):
    msg = _err(tmp_path, 'x_m,y_m,ppm\n' + _rows(GRID_2x3[:-1]), 'incomplete grid')
    assert '(50, 110)' in msg and '1 missing' in msg


@pytest.mark.parametrize('value,match', [('nan', 'NaN'), ('inf', 'NaN/inf'), ('-0.5', 'negative')])
def test_csv_bad_values(tmp_path, value, match):
    rows = list(GRID_2x3)
    rows[4] = (rows[4][0], rows[4][1], value)
    _err(tmp_path, 'x_m,y_m,ppm\n' + _rows(rows), rf'line 6: .*{match}')


def test_csv_nan_coordinate(tmp_path):
    _err(tmp_path, 'x_m,y_m,ppm\nnan,10,1\n', r'line 2: coordinates must be finite')


def test_csv_duplicate_point(tmp_path):
    rows = GRID_2x3 + [GRID_2x3[2]]
    _err(tmp_path, 'x_m,y_m,ppm\n' + _rows(rows), r'line 8: duplicate point \(0, 60\), already '
                                                  r'given on line 4')


def test_csv_non_uniform_spacing(tmp_path):
    rows = [(x, {10.0: 10.0, 60.0: 60.0, 110.0: 120.0}[y], v) for x, y, v in GRID_2x3]
    _err(tmp_path, 'x_m,y_m,ppm\n' + _rows(rows),
         r'line 6: non-uniform y spacing: gap 60 m between y=60 and 120, expected 50 m$')
    # A whole missing grid line reads as a double gap.
    rows = [(x, {10.0: 10.0, 60.0: 60.0, 110.0: 160.0}[y], v) for x, y, v in GRID_2x3]
    _err(tmp_path, 'x_m,y_m,ppm\n' + _rows(rows), r'gap 100 m .* \(a missing grid line\?\)')


def test_csv_non_square_cells(tmp_path):
    rows = [(x * 0.8, y, v) for x, y, v in GRID_2x3]
    _err(tmp_path, 'x_m,y_m,ppm\n' + _rows(rows), 'square')


def test_csv_empty_and_single_point(tmp_path):
    _err(tmp_path, 'x_m,y_m,ppm\n', 'no data rows')
    _err(tmp_path, 'x_m,y_m,ppm\n1,2,3\n', 'single point')


def test_csv_bad_metadata(tmp_path):
    _err(tmp_path, '# metadata: {oops\nx_m,y_m,ppm\n' + _rows(GRID_2x3), r'line 1: bad metadata')


def test_unknown_suffix(tmp_path):
    with pytest.raises(ValueError, match='unknown field format'):
        load_field(tmp_path / 'f.txt')
    with pytest.raises(ValueError, match='unknown field format'):
        save_field(tmp_path / 'f.txt', fft07_surrogate())


def _npz(tmp_path, **arrays):
    p = tmp_path / 'f.npz'
    np.savez(p, **arrays)
    return p


def _npz_err(path, match):
    with pytest.raises(ValueError, match=match) as e:
        load_field(path)
    assert str(path) in str(e.value)


def test_npz_errors(tmp_path):
    good = {'ppm': np.ones((3, 4)), 'resolution': 50.0, 'origin': np.zeros(2)}
    assert load_field(_npz(tmp_path, **good)).grid == Grid(4, 3)
    _npz_err(_npz(tmp_path, ppm=np.ones((3, 4)), origin=np.zeros(2)), "missing key 'resolution'")
    _npz_err(_npz(tmp_path, **{**good, 'ppm': np.ones(12)}), r"\(height, width\)")
    bad = np.ones((3, 4))
    bad[2, 1] = np.nan
    _npz_err(_npz(tmp_path, **{**good, 'ppm': bad}), r'row 2, col 1\]: NaN')
    bad[2, 1] = -3.0
    _npz_err(_npz(tmp_path, **{**good, 'ppm': bad}), r'row 2, col 1\]: negative')
    _npz_err(_npz(tmp_path, **{**good, 'resolution': -1.0}), 'resolution')
    _npz_err(_npz(tmp_path, **{**good, 'metadata_json': np.str_('{x')}), 'metadata_json')
    _npz_err(_npz(tmp_path, **{**good, 'ppm': np.array([[{'a': 1}]], dtype=object)}), 'pickle')


def test_plume_scenario_metadata_is_json():
    sc = plume_scenario(Grid(3, 3), [Source(0, 0, 1.0)], Wind(2.0, 225.0), Stability('C'))
    json.dumps(sc.metadata)
    assert sc.metadata['wind'] == {'speed': 2.0, 'direction_deg': 225.0, 'convention': 'from'}
    assert CSV_HEADER == ('x_m', 'y_m', 'ppm')
