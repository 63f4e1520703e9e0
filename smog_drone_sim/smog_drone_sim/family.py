"""A family of plumes for benchmarks: random steady Gaussian plumes on the FFT07 geometry.

One fixed map (the FFT07 surrogate) lets a planner memorise where the plume is; a benchmark
that tells planners apart needs plumes it has never seen. `random_plume(seed)` draws one
scenario from the same physics as the surrogate (plume.py): 1 to 3 releases at 2 m, anywhere
from 150 m upwind to inside the 500 m x 500 m detector grid, wind from any direction at
1-6 m/s, Pasquill-Gifford class A-F, initial spread 1-5 m, and rates scaled so that the
hottest detector reads 30-500 ppm (log-uniform; the surrogate's is 300). A draw whose plume
misses the grid (under 15 % of the cells above 1 % of the peak) is drawn again from the same
stream, so the seed alone fixes the scenario.

On another mission grid (`grid`) the releases fall anywhere in its area, and the upwind
offset and the initial spread scale with its side (the square root of its area over 500 m),
so that a plume covers a big map too (5 km x 5 km: about one draw in 7 accepted); on the
default grid the draws are exactly those above (committed results depend on them).

The split is by seed and never changes (results name it): plumes `train` k = seed k for
k < 200, plumes `heldout` k = seed 100000 + k for k < 50; no seed is in both. Scenario spec
strings (scenario.scenario_from): 'plume:SEED', 'plume:train:K', 'plume:heldout:K'; a trainer
given 'plume:train' flies a training plume per episode (`episode_plumes`).
"""
from __future__ import annotations

import math

import numpy as np

from smog_common.grid import Grid

from .plume import Scenario, Source, Stability, Wind, plume_scenario

__all__ = ['SPLITS', 'random_plume', 'family_plume', 'family_seeds', 'family_spec',
           'episode_plumes']

#: split -> (first seed, number of plumes)
SPLITS = {'train': (0, 200), 'heldout': (100_000, 50)}
GRID = Grid(10, 10, 50.0)   # the FFT07 detector grid
PEAK_PPM = (30.0, 500.0)
MIN_COVER = 0.15            # fraction of cells above 1 % of the peak
_STREAM = 0x5106            # keeps these draws apart from every other default_rng(seed) use


def family_seeds(split: str) -> range:
    if split not in SPLITS:
        raise ValueError(f'plume split must be one of {sorted(SPLITS)}, got {split!r}')
    first, count = SPLITS[split]
    return range(first, first + count)


def family_spec(split: str, k: int) -> str:
    """The scenario spec of plume k of a split."""
    family_seeds(split)[k]  # validates
    return f'plume:{split}:{k}'


def family_plume(split: str, k: int, grid: Grid | None = None) -> Scenario:
    seeds = family_seeds(split)
    if isinstance(k, bool) or int(k) != k or not 0 <= k < len(seeds):
        raise ValueError(f'plume {split} index must be in [0, {len(seeds)}), got {k!r}')
    sc = random_plume(seeds[int(k)], grid)
    return Scenario(sc.grid, sc.truth, f'plume-{split}-{int(k)}',
                    {**sc.metadata, 'split': split, 'index': int(k)})


def random_plume(seed: int, grid: Grid | None = None) -> Scenario:
    """The scenario of one plume seed on a grid (default GRID; module doc); deterministic."""
    if isinstance(seed, bool) or int(seed) != seed or seed < 0:
        raise ValueError(f'plume seed must be an integer >= 0, got {seed!r}')
    grid = GRID if grid is None else grid
    x0, x1, y0, y1 = grid.extent
    # The map's side over the default's: exactly 1.0 on 500 m x 500 m, the same draws as
    # before grids were chosen. The releases' upwind offset and initial spread scale with it
    # (a narrow plume from a point would miss most of a 5 km map: 1 draw in 30 accepted).
    scale = math.sqrt((x1 - x0) * (y1 - y0)) / 500.0
    rng = np.random.default_rng([_STREAM, int(seed)])
    draws = 0
    while draws < 1000:
        draws += 1
        wind = Wind(speed=rng.uniform(1.0, 6.0), direction_deg=rng.uniform(0.0, 360.0))
        up = -wind.downwind_unit
        sigma0 = rng.uniform(1.0, 5.0) * scale
        stab = Stability(str(rng.choice(list('ABCDEF'))), sigma_y0=sigma0, sigma_z0=sigma0)
        sources = []
        for _ in range(int(rng.integers(1, 4))):
            xy = rng.uniform((x0, y0), (x1, y1)) + up * rng.uniform(0.0, 150.0 * scale)
            sources.append(Source(float(xy[0]), float(xy[1]), float(math.exp(rng.uniform(0, 3)))))
        sc = plume_scenario(grid, sources, wind, stab, receptor_height=2.0)
        peak = float(sc.truth.max())
        target = math.exp(rng.uniform(*np.log(PEAK_PPM)))
        if peak > 0 and (sc.truth > 0.01 * peak).mean() >= MIN_COVER:
            break
    else:  # pragma: no cover - the acceptance rate is about one in two
        raise RuntimeError(f'plume seed {seed}: no plume covers the grid in 1000 draws')
    k = target / peak
    sources = [Source(s.x, s.y, s.q * k, s.height) for s in sources]
    sc = plume_scenario(grid, sources, wind, stab, receptor_height=2.0, name=f'plume-{seed}',
                        metadata={'seed': int(seed), 'draws': draws, 'decimals': 3})
    # Rounded like a detector, as the surrogate is: off-plume cells read exactly 0.
    return Scenario(sc.grid, np.round(sc.truth, 3), sc.name, sc.metadata)


def episode_plumes(spec: str, mission_seed: int, grid: Grid | None = None):
    """For spec 'plume:train' or 'plume:heldout': the function episode -> Scenario that
    flies plume default_rng([stream, mission_seed, episode]).integers(count) of the split in
    each episode (its own stream: the start cells' draws stay the Coordinator's), on `grid`;
    None for any other spec (one scenario for every episode)."""
    split = spec[len('plume:'):] if spec.startswith('plume:') else ''
    if split not in SPLITS:
        return None
    count = len(family_seeds(split))
    cache: dict[int, Scenario] = {}

    def plume_of(episode: int) -> Scenario:
        k = int(np.random.default_rng([_STREAM, int(mission_seed), int(episode)]).integers(count))
        if k not in cache:
            cache[k] = family_plume(split, k, grid)
        return cache[k]

    return plume_of
