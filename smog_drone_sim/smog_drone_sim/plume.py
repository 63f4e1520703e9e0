"""Ground-truth fields x^t: steady Gaussian plumes, the FFT07 surrogate, scenario files.

The paper (V.A) maps FFT07 trial 28: 100 photoionization detectors 50 m apart, 2 m above
ground, propylene released at 2 m from three sources, steady plume. Those data are not
redistributable here, so `fft07_surrogate()` is a steady three-source Gaussian plume on the
same geometry, calibrated to what the paper states about the trial-28 map. Users with the real
trial (or any other field) load it with `load_field` (formats: scenarios/README.md).
"""
from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from smog_common.grid import Grid

__all__ = [
    'Source', 'Wind', 'Stability', 'Scenario', 'plume_concentration', 'plume_scenario',
    'fft07_surrogate', 'load_field', 'save_field', 'CSV_HEADER',
    'PPM_PER_G_M3_PROPYLENE',
]

# ppm(v) of propylene per g/m^3 at 25 degC, 1 atm: 1e6 * 0.024465 m^3/mol / 42.08 g/mol.
PPM_PER_G_M3_PROPYLENE = 1e6 * 0.024465 / 42.08

CSV_HEADER = ('x_m', 'y_m', 'ppm')

# Briggs (1973) open-country fits of the Pasquill-Gifford curves, x in metres:
# sigma_y = ay x (1 + 0.0001 x)^-1/2, sigma_z = az x (1 + bz x)^pz.
_BRIGGS_RURAL = {
    'A': (0.22, 0.20, 0.0, 0.0),
    'B': (0.16, 0.12, 0.0, 0.0),
    'C': (0.11, 0.08, 0.0002, -0.5),
    'D': (0.08, 0.06, 0.0015, -0.5),
    'E': (0.06, 0.03, 0.0003, -1.0),
    'F': (0.04, 0.016, 0.0003, -1.0),
}


def _finite(name, value, *, positive=False, nonneg=False):
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise TypeError(f'{name} must be a number, got {value!r}') from None
    if not math.isfinite(v):
        raise ValueError(f'{name} must be finite, got {value!r}')
    if positive and v <= 0.0:
        raise ValueError(f'{name} must be > 0, got {value!r}')
    if nonneg and v < 0.0:
        raise ValueError(f'{name} must be >= 0, got {value!r}')
    return v


@dataclass(frozen=True)
class Source:
    """Continuous point release at (x, y) ENU metres, `q` g/s, `height` m above ground."""

    x: float
    y: float
    q: float
    height: float = 2.0  # FFT07 released at 2 m

    def __post_init__(self):
        object.__setattr__(self, 'x', _finite('Source.x', self.x))
        object.__setattr__(self, 'y', _finite('Source.y', self.y))
        object.__setattr__(self, 'q', _finite('Source.q', self.q, nonneg=True))
        object.__setattr__(self, 'height', _finite('Source.height', self.height, nonneg=True))


@dataclass(frozen=True)
class Wind:
    """Steady, uniform wind.

    `direction_deg` is measured clockwise from north. With convention 'from' (the default,
    meteorological) it is where the wind comes from: 270 is a westerly, blowing towards +x
    (east). With 'towards' it is where the air goes: 90 is the same westerly.
    """

    speed: float
    direction_deg: float
    convention: str = 'from'

    def __post_init__(self):
        # The Gaussian plume divides by u: calm winds are outside its validity.
        object.__setattr__(self, 'speed', _finite('Wind.speed', self.speed, positive=True))
        object.__setattr__(self, 'direction_deg', _finite('Wind.direction_deg', self.direction_deg))
        if self.convention not in ('from', 'towards'):
            raise ValueError(f"Wind.convention must be 'from' or 'towards', "
                             f"got {self.convention!r}")

    @property
    def downwind_unit(self) -> np.ndarray:
        """Unit ENU vector [east, north] the air moves towards."""
        theta = math.radians(self.direction_deg + (180.0 if self.convention == 'from' else 0.0))
        return np.array([math.sin(theta), math.cos(theta)])


@dataclass(frozen=True)
class Stability:
    """Plume growth with downwind distance x: sigma = sqrt(sigma0^2 + f(x)^2).

    f is the Briggs open-country Pasquill-Gifford curve of `pg_class` (A very unstable ..
    F stable), or, when `power_law` = (a_y, b_y, a_z, b_z) is given, sigma_y = a_y x^b_y and
    sigma_z = a_z x^b_z. sigma_y0, sigma_z0 (m) are the initial spread of the release; they
    keep the near-source concentration finite (a detector a few metres downwind of a point
    source would otherwise read without bound).
    """

    pg_class: str = 'D'
    power_law: tuple[float, float, float, float] | None = None
    sigma_y0: float = 0.0
    sigma_z0: float = 0.0

    def __post_init__(self):
        if self.power_law is None:
            if self.pg_class not in _BRIGGS_RURAL:
                raise ValueError(f'Stability.pg_class must be one of A-F, got {self.pg_class!r}')
        else:
            pl = tuple(_finite('Stability.power_law', v, positive=True) for v in self.power_law)
            if len(pl) != 4:
                raise ValueError('Stability.power_law must be (a_y, b_y, a_z, b_z)')
            object.__setattr__(self, 'power_law', pl)
        for name in ('sigma_y0', 'sigma_z0'):
            v = _finite(f'Stability.{name}', getattr(self, name), nonneg=True)
            object.__setattr__(self, name, v)

    def sigmas(self, x) -> tuple[np.ndarray, np.ndarray]:
        """(sigma_y, sigma_z) in metres at downwind distances x >= 0 (m)."""
        x = np.maximum(np.asarray(x, dtype=np.float64), 0.0)
        if self.power_law is not None:
            ay, by, az, bz = self.power_law
            sy, sz = ay * x ** by, az * x ** bz
        else:
            ay, az, cz, pz = _BRIGGS_RURAL[self.pg_class]
            sy = ay * x / np.sqrt(1.0 + 1e-4 * x)
            sz = az * x * (1.0 + cz * x) ** pz
        return np.hypot(sy, self.sigma_y0), np.hypot(sz, self.sigma_z0)


def plume_concentration(coords, sources, wind: Wind, stability: Stability,
                        receptor_height: float = 2.0,
                        ppm_per_g_m3: float = PPM_PER_G_M3_PROPYLENE) -> np.ndarray:
    """Steady Gaussian-plume concentration (ppm) at receptors `coords` (n, 2) metres.

    Sum over sources of q / (2 pi u sy sz) exp(-c^2 / 2 sy^2)
    [exp(-(z - H)^2 / 2 sz^2) + exp(-(z + H)^2 / 2 sz^2)], the second term being the image
    source of a perfectly reflecting ground; c the crosswind offset. Receptors upwind of a
    source (or exactly at it with no initial spread) get nothing from it.
    """
    xy = np.asarray(coords, dtype=np.float64).reshape(-1, 2)
    z = _finite('receptor_height', receptor_height, nonneg=True)
    sources = list(sources)
    out = np.zeros(xy.shape[0])
    if not sources:
        return out
    src = np.array([[s.x, s.y] for s in sources])
    q = np.array([s.q for s in sources])[:, None]
    h = np.array([s.height for s in sources])[:, None]
    ux, uy = wind.downwind_unit
    d = xy[None, :, :] - src[:, None, :]                  # (S, n, 2)
    along = d[..., 0] * ux + d[..., 1] * uy
    cross = -d[..., 0] * uy + d[..., 1] * ux
    sy, sz = stability.sigmas(along)
    downwind = (along > 0.0) & (sy > 0.0) & (sz > 0.0)
    with np.errstate(divide='ignore', invalid='ignore'):
        c = (q / (2.0 * math.pi * wind.speed * sy * sz)
             * np.exp(-0.5 * (cross / sy) ** 2)
             * (np.exp(-0.5 * ((z - h) / sz) ** 2) + np.exp(-0.5 * ((z + h) / sz) ** 2)))
    c = np.where(downwind, c, 0.0)
    return ppm_per_g_m3 * c.sum(axis=0)


@dataclass(frozen=True, eq=False)
class Scenario:
    """A ground-truth field x^t (ppm, (n,) in cell order) on a grid, with provenance."""

    grid: Grid
    truth: np.ndarray
    name: str = 'scenario'
    metadata: dict = field(default_factory=dict)

    def __post_init__(self):
        if not isinstance(self.grid, Grid):
            raise TypeError(f'Scenario.grid must be a Grid, got {type(self.grid).__name__}')
        t = np.array(self.truth, dtype=np.float64).reshape(-1)
        if t.shape != (self.grid.n,):
            raise ValueError(f'Scenario.truth must have {self.grid.n} values for a '
                             f'{self.grid.height} x {self.grid.width} grid, got {t.size}')
        if not np.all(np.isfinite(t)):
            raise ValueError('Scenario.truth must be finite')
        if np.any(t < 0):
            raise ValueError('Scenario.truth must be >= 0 ppm')
        t.setflags(write=False)  # shared by env, nodes and BLUE: nobody edits the truth
        object.__setattr__(self, 'truth', t)
        object.__setattr__(self, 'metadata', dict(self.metadata))

    @property
    def truth_2d(self) -> np.ndarray:
        """(height, width) view, row 0 = south (flip it for an image with north up)."""
        return self.truth.reshape(self.grid.shape)

    def stats(self) -> dict:
        """min, max, mean, std (population, ddof=0) in ppm, and the grid size."""
        t = self.truth
        return {'min': float(t.min()), 'max': float(t.max()), 'mean': float(t.mean()),
                'std': float(t.std()), 'n': self.grid.n, 'width': self.grid.width,
                'height': self.grid.height, 'resolution': self.grid.resolution}


def plume_scenario(grid: Grid, sources, wind: Wind, stability: Stability,
                   receptor_height: float = 2.0, name: str = 'gaussian-plume',
                   metadata: dict | None = None) -> Scenario:
    """Scenario whose truth is the steady Gaussian plume sampled at the cell centres."""
    sources = tuple(sources)
    truth = plume_concentration(grid.coords, sources, wind, stability, receptor_height)
    meta = {'kind': 'gaussian-plume', 'sources': [asdict(s) for s in sources],
            'wind': asdict(wind), 'stability': asdict(stability),
            'receptor_height_m': float(receptor_height), 'units': 'ppm'}
    meta.update(metadata or {})
    return Scenario(grid, truth, name, meta)


# FFT07 trial-28 surrogate. Geometry from the paper (10 x 10 detectors 50 m apart, 2 m
# receptors and releases); the rest was found, not measured: a random search over source
# positions (western, upwind half), wind from 240-270 deg, classes B-D, sigma0 1-3 m at
# u = 2 m/s, with the three release rates fitted by least squares to max 300, mean 14,
# std 34 ppm; the best layout was kept, rates rounded to 0.1 g/s. Result: max 298.9,
# mean 13.97, std 34.22 ppm, half of the cells above 1 ppm, the upwind corner clean.
# The rates are what a Gaussian plume needs to read ~300 ppm at 50 m spacing, not FFT07's.
FFT07_SURROGATE_SOURCES = (Source(45.0, 175.0, 191.3), Source(10.0, 50.0, 119.8),
                           Source(20.0, 285.0, 64.3))
FFT07_SURROGATE_WIND = Wind(speed=2.0, direction_deg=240.0, convention='from')
FFT07_SURROGATE_STABILITY = Stability('D', sigma_y0=3.0, sigma_z0=3.0)
FFT07_TARGETS = {'max': 300.0, 'std': 34.0, 'mean': 14.0}


def fft07_surrogate(wind_from_deg: float | None = None, grid: Grid | None = None) -> Scenario:
    """Default scenario: deterministic three-source plume standing in for FFT07 trial 28;
    wind_from_deg: the same releases under a turned wind (a changed plume).

    grid: where it is sampled (default: the paper's 10 x 10 detectors 50 m apart). The
    releases are physical positions in the map's metres, not cells: on a larger area the same
    plume is seen on more cells (most of them far downwind or clean), on a finer grid in more
    detail; it is calibrated (max, mean, std) on the default grid only."""
    wind = FFT07_SURROGATE_WIND if wind_from_deg is None else \
        dataclasses.replace(FFT07_SURROGATE_WIND, direction_deg=float(wind_from_deg))
    name = 'fft07-trial28-surrogate' + ('' if wind_from_deg is None else
                                        f'-wind{float(wind_from_deg):g}')
    sc = plume_scenario(
        Grid() if grid is None else grid, FFT07_SURROGATE_SOURCES, wind,
        FFT07_SURROGATE_STABILITY, receptor_height=2.0, name=name,
        metadata={'note': 'Gaussian-plume surrogate calibrated to the paper\'s description of '
                          'FFT07 trial 28; not the trial data',
                  'targets': dict(FFT07_TARGETS), 'decimals': 3})
    # Reported at 0.001 ppm like a detector: the plume's far tails (down to 1e-78 ppm) become
    # the exact zeros real detectors give off-plume, and the example CSV stays readable.
    return Scenario(sc.grid, np.round(sc.truth, 3), sc.name, sc.metadata)


# ---------------------------------------------------------------- scenario files

def _levels(values, tol):
    """Distinct grid-line coordinates (sorted) and each value's level index."""
    order = np.argsort(values, kind='stable')
    v = values[order]
    new = np.concatenate([[True], np.diff(v) > tol])
    idx_sorted = np.cumsum(new) - 1
    idx = np.empty_like(idx_sorted)
    idx[order] = idx_sorted
    return v[new], idx


def _grid_from_points(where, xy, linenos, tol):
    """Infer the regular Grid the points sit on; map each point to its cell."""
    if xy.shape[0] == 0:
        raise ValueError(f'{where}: no data rows')
    axes = []
    for k, name in enumerate('xy'):
        lv, idx = _levels(xy[:, k], tol)
        gaps = np.diff(lv)
        if gaps.size:
            # The smallest gap is the spacing: a larger one is then a missing grid line or a
            # misplaced point, which is what the message should point at.
            res = float(gaps.min())
            bad = np.flatnonzero(np.abs(gaps - res) > tol)
            if bad.size:
                b = bad[0]
                line = linenos[np.flatnonzero(idx == b + 1)[0]]
                whole = abs(gaps[b] / res - round(gaps[b] / res)) * res <= tol
                hint = ' (a missing grid line?)' if whole else ''
                raise ValueError(f'{where}: line {line}: non-uniform {name} spacing: gap '
                                 f'{gaps[b]:g} m between {name}={lv[b]:g} and {lv[b + 1]:g}, '
                                 f'expected {res:g} m{hint}')
        else:
            res = None
        axes.append((lv, idx, res))
    (xl, col, rx), (yl, row, ry) = axes
    if rx is None and ry is None:
        raise ValueError(f'{where}: a single point does not define a grid spacing')
    if rx is not None and ry is not None and abs(rx - ry) > tol:
        raise ValueError(f'{where}: x spacing {rx:g} m differs from y spacing {ry:g} m '
                         f'(cells must be square)')
    res = rx if rx is not None else ry
    grid = Grid(len(xl), len(yl), res, (float(xl[0]) - res / 2, float(yl[0]) - res / 2))
    cells = row * grid.width + col
    seen = np.full(grid.n, -1)
    for i, c in enumerate(cells):
        if seen[c] >= 0:
            raise ValueError(f'{where}: line {linenos[i]}: duplicate point '
                             f'({xy[i, 0]:g}, {xy[i, 1]:g}), already given on line '
                             f'{linenos[seen[c]]}')
        seen[c] = i
    missing = np.flatnonzero(seen < 0)
    if missing.size:
        pts = ', '.join(f'({x:g}, {y:g})' for x, y in grid.coords[missing[:3]])
        raise ValueError(f'{where}: incomplete grid: {len(xl)} x-lines x {len(yl)} y-lines need '
                         f'{grid.n} points, {missing.size} missing, e.g. {pts}')
    return grid, cells


def _check_values(where, ppm, linenos):
    bad = np.flatnonzero(~np.isfinite(ppm))
    if bad.size:
        raise ValueError(f'{where}: line {linenos[bad[0]]}: ppm is {ppm[bad[0]]} '
                         f'(NaN/inf not allowed)')
    bad = np.flatnonzero(ppm < 0)
    if bad.size:
        raise ValueError(f'{where}: line {linenos[bad[0]]}: negative concentration '
                         f'{ppm[bad[0]]:g} ppm')


def _load_csv(path: Path, tol: float) -> Scenario:
    where = str(path)
    name, meta = path.stem, {}
    rows, linenos = [], []
    header_seen = False
    with open(path, newline='', encoding='utf-8-sig') as fh:  # -sig: files saved by Excel
        for lineno, line in enumerate(fh, start=1):
            text = line.strip()
            if not text:
                continue
            if text.startswith('#'):
                body = text[1:].strip()
                if body.startswith('name:'):
                    name = body[5:].strip() or name
                elif body.startswith('metadata:'):
                    try:
                        meta = json.loads(body[9:])
                    except json.JSONDecodeError as e:
                        raise ValueError(f'{where}: line {lineno}: bad metadata JSON: '
                                         f'{e}') from None
                continue
            fields = next(csv.reader(io.StringIO(text)))
            if not header_seen:
                if tuple(f.strip() for f in fields) != CSV_HEADER:
                    raise ValueError(f'{where}: line {lineno}: header must be exactly '
                                     f'{",".join(CSV_HEADER)!r}, got {text!r}')
                header_seen = True
                continue
            if len(fields) != 3:
                raise ValueError(f'{where}: line {lineno}: expected 3 fields '
                                 f'{",".join(CSV_HEADER)}, got {len(fields)}: {text!r}')
            try:
                rows.append([float(f) for f in fields])
            except ValueError:
                raise ValueError(f'{where}: line {lineno}: not a number in {text!r}') from None
            linenos.append(lineno)
    if not header_seen:
        raise ValueError(f'{where}: no header line {",".join(CSV_HEADER)!r}')
    data = np.array(rows, dtype=np.float64).reshape(-1, 3)
    linenos = np.array(linenos)
    bad = np.flatnonzero(~np.all(np.isfinite(data[:, :2]), axis=1))
    if bad.size:
        raise ValueError(f'{where}: line {linenos[bad[0]]}: coordinates must be finite')
    _check_values(where, data[:, 2], linenos)
    grid, cells = _grid_from_points(where, data[:, :2], linenos, tol)
    truth = np.empty(grid.n)
    truth[cells] = data[:, 2]
    meta.setdefault('source_file', str(path))
    return Scenario(grid, truth, name, meta)


def _load_npz(path: Path) -> Scenario:
    where = str(path)
    try:
        with np.load(path, allow_pickle=False) as z:  # no pickles from files we did not write
            arrays = {k: z[k] for k in z.files}
    except ValueError as e:
        raise ValueError(f'{where}: cannot read npz without pickles: {e}') from None
    for key in ('ppm', 'resolution', 'origin'):
        if key not in arrays:
            raise ValueError(f"{where}: missing key {key!r} (need 'ppm', 'resolution', 'origin')")
    ppm = arrays['ppm']
    if ppm.ndim != 2 or 0 in ppm.shape or not np.issubdtype(ppm.dtype, np.number):
        raise ValueError(f"{where}: key 'ppm' must be a numeric (height, width) array, "
                         f"got shape {ppm.shape} dtype {ppm.dtype}")
    ppm = ppm.astype(np.float64)
    bad = np.argwhere(~np.isfinite(ppm))
    if bad.size:
        raise ValueError(f"{where}: key 'ppm' [row {bad[0][0]}, col {bad[0][1]}]: "
                         f"NaN/inf not allowed")
    bad = np.argwhere(ppm < 0)
    if bad.size:
        r, c = bad[0]
        raise ValueError(f"{where}: key 'ppm' [row {r}, col {c}]: negative concentration "
                         f"{ppm[r, c]:g} ppm")
    try:
        res = float(np.asarray(arrays['resolution']).reshape(()))
        origin = tuple(float(v) for v in np.asarray(arrays['origin'], dtype=np.float64).reshape(2))
        grid = Grid(ppm.shape[1], ppm.shape[0], res, origin)
    except (ValueError, TypeError) as e:
        raise ValueError(f"{where}: bad 'resolution'/'origin': {e}") from None
    name = str(arrays['name']) if 'name' in arrays else path.stem
    meta = {}
    if 'metadata_json' in arrays:
        try:
            meta = json.loads(str(arrays['metadata_json']))
        except json.JSONDecodeError as e:
            raise ValueError(f"{where}: key 'metadata_json': bad JSON: {e}") from None
    meta.setdefault('source_file', str(path))
    return Scenario(grid, ppm.reshape(-1), name, meta)


def load_field(path, tol: float = 1e-3) -> Scenario:
    """Load a ground-truth field from .csv or .npz (formats in scenarios/README.md).

    tol (m, CSV only): coordinates closer than this are the same grid line. Errors are
    ValueErrors naming the file (and line for CSV).
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == '.csv':
        return _load_csv(path, tol)
    if suffix == '.npz':
        return _load_npz(path)
    raise ValueError(f'{path}: unknown field format {suffix!r} (use .csv or .npz)')


def save_field(path, scenario: Scenario) -> Path:
    """Write a scenario as .csv or .npz so that load_field gives it back exactly."""
    path = Path(path)
    suffix = path.suffix.lower()
    meta = {k: v for k, v in scenario.metadata.items() if k != 'source_file'}
    meta_json = json.dumps(meta, sort_keys=True, default=str)
    name = ' '.join(str(scenario.name).split())  # one line in a CSV comment
    if suffix == '.csv':
        lines = [f'# name: {name}', f'# metadata: {meta_json}', ','.join(CSV_HEADER)]
        # repr is the shortest text that parses back to the same double.
        lines += [f'{x!r},{y!r},{v!r}' for (x, y), v in
                  zip(scenario.grid.coords.tolist(), scenario.truth.tolist())]
        path.write_text('\n'.join(lines) + '\n', encoding='utf-8')
    elif suffix == '.npz':
        np.savez(path, ppm=scenario.truth_2d, resolution=np.float64(scenario.grid.resolution),
                 origin=np.array(scenario.grid.origin), name=np.str_(name),
                 metadata_json=np.str_(meta_json))
    else:
        raise ValueError(f'{path}: unknown field format {suffix!r} (use .csv or .npz)')
    return path
