"""Scenarios on the mission's grid: the generated ones are made on it, a field file must be
on it, and the default grid's draws are those committed results were made from."""
import time

import numpy as np
import pytest

from smog_common.grid import Grid
from smog_common.mission import MissionConfig
from smog_drone_sim.family import MIN_COVER, episode_plumes, family_plume, random_plume
from smog_drone_sim.plume import Scenario, fft07_surrogate, save_field
from smog_drone_sim.scenario import mission_fields, scenario_from

BIG = Grid(20, 20, 50.0)


def test_the_surrogate_releases_are_places_not_cells():
    # The same releases on a larger area: the default 500 m x 500 m is its south-west corner.
    for wind in (None, 300.0):
        small, big = fft07_surrogate(wind), fft07_surrogate(wind, BIG)
        assert big.grid == BIG
        np.testing.assert_array_equal(big.truth_2d[:10, :10], small.truth_2d)
        assert big.truth.sum() > small.truth.sum()
    fine = fft07_surrogate(grid=Grid(20, 20, 25.0))   # the same area in more detail
    assert fine.grid.extent == small.grid.extent and fine.truth.max() > 0.5 * small.truth.max()


@pytest.mark.parametrize('spec', ['', 'fft07', 'fft07:wind_from=300', 'plume:7',
                                  'plume:train:3', 'plume:heldout:2'])
def test_every_generated_spec_is_made_on_the_mission_grid(spec):
    grid = Grid(20, 15, 30.0)
    assert scenario_from(spec, grid).grid == grid
    assert scenario_from(spec).grid == Grid()   # no grid: the default one


def test_the_default_grid_keeps_the_family_draws():
    for seed in (0, 1, 100_003):
        a, b = random_plume(seed), random_plume(seed, Grid())
        np.testing.assert_array_equal(a.truth, b.truth)
        assert a.metadata == b.metadata
    np.testing.assert_array_equal(family_plume('train', 4).truth,
                                  family_plume('train', 4, Grid(10, 10, 50.0)).truth)


@pytest.mark.parametrize('grid', [Grid(50, 50, 50.0), Grid(100, 100, 10.0), Grid(40, 5, 50.0)])
def test_the_family_covers_a_big_or_long_map(grid):
    for seed in range(5):
        sc = random_plume(seed, grid)
        assert sc.grid == grid and (sc.truth > 0.01 * sc.truth.max()).mean() >= MIN_COVER
        np.testing.assert_array_equal(sc.truth, random_plume(seed, grid).truth)
    plumes = episode_plumes('plume:train', 0, grid)
    assert plumes(3).grid == grid


def test_a_field_file_must_be_on_the_mission_grid(tmp_path):
    grid = Grid(4, 3, 30.0)
    path = str(save_field(tmp_path / 'f.npz', Scenario(grid, np.arange(12.0), 'f')))
    assert scenario_from(path).grid == grid                      # no mission grid: its own
    assert scenario_from(path, Grid(4, 3, 30.0)).grid == grid
    with pytest.raises(ValueError) as e:
        scenario_from(path, Grid())
    assert str(e.value) == (f"field file {path} is on a grid of 4 x 3 cells of 30 m; the "
                            "mission's is 10 x 10 cells of 50 m (set grid_width, grid_height "
                            "and resolution to the file's)")
    mission = MissionConfig(n_drones=2, grid_width=4, grid_height=3, resolution=30.0)
    f = mission_fields(mission, path)
    assert f.grid == grid and f.x_b.shape == (12,)
    with pytest.raises(ValueError, match='on a grid of 4 x 3 cells'):
        mission_fields(MissionConfig(), path)
    with pytest.raises(ValueError, match='on a grid of 4 x 3 cells'):
        mission_fields(MissionConfig(), '', background=path)     # x_b from a file, too


def test_a_100_by_100_mission_is_made_fast():
    # 10 000 cells: the background is drawn by the FFT sampler (background.DENSE_MAX_N).
    config = MissionConfig(grid_width=100, grid_height=100)
    t0 = time.perf_counter()
    for spec in ('', 'plume:train:0'):
        f = mission_fields(config, spec)
        assert f.grid == Grid(100, 100, 50.0) and f.x_b.shape == f.truth.shape == (10_000,)
        assert np.all(f.x_b >= f.truth)    # bias 'over'
    assert time.perf_counter() - t0 < 5.0
