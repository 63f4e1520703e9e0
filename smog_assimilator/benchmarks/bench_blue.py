"""Benchmark of smog_assimilator.blue against sklearn's GP and the dense textbook formula.

    python smog_assimilator/benchmarks/bench_blue.py           # full table (a few minutes)
    python smog_assimilator/benchmarks/bench_blue.py --quick   # n <= 10000 subset, seconds
    python smog_assimilator/benchmarks/bench_blue.py --slot    # per-slot table only (n = 1e4)

The per-slot table (also in the full and --quick runs, at n = 2500 with --quick) times one
mission slot: 8 drones' readings added to ~1e3 so far, by SequentialBlue.extend against
today's re-solve of all readings (blue_analysis, compute_variance=True), both followed by the
8 counterfactual means the difference reward needs, delta = 0.014 /m.

Everything runs on one BLAS thread (set before numpy is imported, and threadpoolctl), all
methods in the same process and run, best of a few repeats. Problems: regular square-ish
grids of 50 m cells, random distinct observed cells, alpha = 0.3, delta = 0.015 /m, v0 = 0
(the paper's case; both BLUE and sklearn then use a 1e-10 normalised jitter).
"""

import os

for _var in ('OMP_NUM_THREADS', 'OPENBLAS_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ[_var] = '1'

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import resource  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import tracemalloc  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

try:
    from threadpoolctl import threadpool_limits  # noqa: E402
except ImportError:  # pragma: no cover - the env vars above already pin BLAS
    threadpool_limits = None

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from smog_assimilator.blue import BlueParams, blue_analysis  # noqa: E402
from smog_assimilator.sequential import SequentialBlue  # noqa: E402

ALPHA, DELTA, V0, RES = 0.3, 0.015, 0.0, 50.0
N_DRONES = 10
FULL_N = (100, 2500, 10000, 40000, 1000000)
FULL_M = (10, 50, 200)
QUICK_N = (100, 2500, 10000)
QUICK_M = (10, 200)
SKLEARN_MAX_N = 40000
DENSE_MAX_N = 10000
SLOT_DELTA, SLOT_DRONES, SLOT_READINGS = 0.014, 8, 1000
SLOT_GRID, SLOT_GRID_QUICK = (100, 100), (50, 50)
# (label, v0, flight): 'walk' = each drone to a random one of its 8 neighbours per slot
# (revisits: repeats), 'spread' = 8 random distinct cells per slot (k ~ m: the worst case for
# v0 = 0), 'return' = spread, then the last slot back to the first slot's cells (v0 > 0: 8
# noise changes at the first rows of L, the worst case for the rank-one updates).
SLOT_CASES = (('v0=0, walk', 0.0, 'walk'), ('v0=0, spread', 0.0, 'spread'),
              ('v0=0.5, walk', 0.5, 'walk'), ('v0=0.5, return', 0.5, 'return'))


def grid_shape(n):
    """Square-ish H x W = n (H the largest divisor <= sqrt(n))."""
    h = int(math.isqrt(n))
    while n % h:
        h -= 1
    return h, n // h


def make_problem(n, m, seed=0):
    h, w = grid_shape(n)
    row, col = np.divmod(np.arange(n), w)
    coords = np.column_stack([(col + 0.5) * RES, (row + 0.5) * RES])
    rng = np.random.default_rng(seed)
    x_b = rng.uniform(0.0, 100.0, n)
    cells = rng.choice(n, size=min(m, n), replace=False)
    y = x_b[cells] * rng.uniform(0.7, 1.1, cells.size)
    # The newest reading of each of N drones = the last N observations, one group each.
    groups = [[i] for i in range(max(0, cells.size - N_DRONES), cells.size)]
    return x_b, cells, y, coords, groups


def best_time(fn, budget=1.0, max_reps=7, min_reps=2):
    """Best wall time over repeats (more repeats for fast calls); returns (seconds, result)."""
    best, out, spent, reps = math.inf, None, 0.0, 0
    while reps < min_reps or (reps < max_reps and spent < budget):
        t0 = time.perf_counter()
        out = fn()
        dt = time.perf_counter() - t0
        best, spent, reps = min(best, dt), spent + dt, reps + 1
    return best, out


def sklearn_gp(x_b, cells, y, coords, with_std):
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import ConstantKernel, Matern
    sigma = BlueParams(ALPHA, DELTA, V0).sigma(x_b)
    s_o = sigma[cells]
    kernel = ConstantKernel(1.0, constant_value_bounds='fixed') * Matern(
        length_scale=1.0 / DELTA, length_scale_bounds='fixed', nu=0.5)
    noise = np.maximum(V0 / s_o ** 2, BlueParams(ALPHA, DELTA, V0).jitter)
    gp = GaussianProcessRegressor(kernel, alpha=noise, optimizer=None)
    gp.fit(coords[cells], (y - x_b[cells]) / s_o)
    if with_std:
        z, z_std = gp.predict(coords, return_std=True)
        return x_b + sigma * z, sigma ** 2 * z_std ** 2
    return x_b + sigma * gp.predict(coords), None


def dense_formula(x_b, cells, y, coords):
    """Textbook BLUE with the n x n B built densely."""
    sigma = BlueParams(ALPHA, DELTA, V0).sigma(x_b)
    d = np.hypot(coords[:, None, 0] - coords[None, :, 0], coords[:, None, 1] - coords[None, :, 1])
    B = np.exp(-DELTA * d, out=d)
    B *= sigma[:, None]
    B *= sigma[None, :]
    BHt = B[:, cells]                                  # B H^T
    S = BHt[cells] + V0 * np.eye(cells.size)           # H B H^T + R
    S[np.diag_indices_from(S)] += 1e-10 * sigma[cells] ** 2  # same jitter as the engine
    Kt = np.linalg.solve(S, BHt.T)                     # K^T
    x_a = x_b + Kt.T @ (y - x_b[cells])
    var = np.diag(B) - np.einsum('ij,ji->i', Kt.T, BHt.T)  # diag(B - K H B)
    return x_a, var


def rel_err(a, b, scale=None):
    return float(np.abs(a - b).max() / (np.abs(b).max() if scale is None else scale))


def fmt_ms(t):
    if t is None:
        return f"{'skipped':>9}"
    return f'{t * 1e3:9.2f}' if t < 10 else f'{t:8.1f}s'


def run_row(n, m, quick):
    x_b, cells, y, coords, groups = make_problem(n, m)
    call = dict(x_b=x_b, cells=cells, y=y, coords=coords, alpha=ALPHA, delta=DELTA, v0=V0)
    blue_analysis(**call)  # warm the offset-table cache, as in a running mission
    t_xa, res = best_time(lambda: blue_analysis(**call))
    t_var, res_v = best_time(lambda: blue_analysis(**call, compute_variance=True))
    t_grp, res_g = best_time(lambda: blue_analysis(**call, groups=groups))
    t_sep, _ = best_time(lambda: res.counterfactuals(groups))
    t_mean, _ = best_time(lambda: res.counterfactual_means(groups), max_reps=20)
    row = dict(n=n, m=m, k=cells.size, grid='x'.join(map(str, grid_shape(n))), t_xa=t_xa,
               t_var=t_var,
               cf_extra=(t_grp - t_xa) / t_xa, cf_sep=t_sep / t_xa, cf_means=t_mean / t_xa,
               t_sk=None, t_sk_std=None, t_dense=None, err=None)
    errs = []
    prior_var = float((BlueParams(ALPHA, DELTA, V0).sigma(x_b) ** 2).max())
    if n <= SKLEARN_MAX_N:
        reps = dict(budget=1.0, max_reps=5)
        row['t_sk'], (xs, _) = best_time(lambda: sklearn_gp(x_b, cells, y, coords, False), **reps)
        row['t_sk_std'], (xs, vs) = best_time(lambda: sklearn_gp(x_b, cells, y, coords, True),
                                              **reps)
        errs += [rel_err(res.x_a, xs), rel_err(res_v.variance, vs, prior_var)]
    if n <= DENSE_MAX_N and not (quick and n > 2500):
        row['t_dense'], (xd, vd) = best_time(lambda: dense_formula(x_b, cells, y, coords),
                                             budget=2.0, max_reps=3)
        errs += [rel_err(res.x_a, xd), rel_err(res_v.variance, vd, prior_var)]
    if errs:
        row['err'] = max(errs)
    # Counterfactuals must agree with the analysis-pass ones.
    assert np.allclose(res_g.counterfactuals(), res.counterfactuals(groups), rtol=1e-9, atol=1e-9)
    return row


def slot_flights(h, w, slots, flight, rng):
    """Cells per slot, (slots, SLOT_DRONES)."""
    n = h * w
    if flight in ('spread', 'return'):
        out = np.array([rng.choice(n, SLOT_DRONES, replace=False) for _ in range(slots)])
        if flight == 'return':
            out[-1] = out[0]
        return out
    row, col = np.divmod(rng.choice(n, SLOT_DRONES, replace=False), w)
    out = []
    for _ in range(slots):
        out.append(row * w + col)
        step = rng.integers(0, 8, SLOT_DRONES)  # one of the 8 neighbours, bounced off the edge
        dr = np.array([-1, -1, -1, 0, 0, 1, 1, 1])[step]
        dc = np.array([-1, 0, 1, -1, 1, -1, 0, 1])[step]
        row = np.where((row + dr < 0) | (row + dr >= h), row - dr, row + dr)
        col = np.where((col + dc < 0) | (col + dc >= w), col - dc, col + dc)
    return np.array(out)


def traced_peak_mib(fn):
    tracemalloc.start()
    fn()
    peak = tracemalloc.get_traced_memory()[1] / 2 ** 20
    tracemalloc.stop()
    return peak


def slot_row(h, w, v0, flight, seed=0):
    """One slot bringing the readings to SLOT_READINGS: incremental vs re-solve."""
    n = h * w
    row, col = np.divmod(np.arange(n), w)
    coords = np.column_stack([(col + 0.5) * RES, (row + 0.5) * RES])
    rng = np.random.default_rng(seed)
    truth = rng.uniform(0.0, 100.0, n)
    x_b = truth * rng.uniform(1.0, 1.6, n)
    params = BlueParams(ALPHA, SLOT_DELTA, v0)
    seq = SequentialBlue(x_b, coords, params)
    flights = slot_flights(h, w, SLOT_READINGS // SLOT_DRONES, flight, rng)
    y = truth[flights] + (math.sqrt(v0) * rng.standard_normal(flights.shape) if v0 else 0.0)
    prev = seq.start()
    for cells, ppm in zip(flights[:-1], y[:-1]):
        prev = seq.extend(prev, cells, ppm)
    cells, ppm = flights[-1], y[-1]
    all_cells, all_y = flights.reshape(-1), y.reshape(-1)
    m = all_cells.size
    groups = [[i] for i in range(m - SLOT_DRONES, m)]

    def incremental():
        res = seq.extend(prev, cells, ppm)
        return res, res.counterfactual_means(groups)

    def resolve():
        res = blue_analysis(x_b, all_cells, all_y, coords, params=params, alpha=None,
                            delta=None, compute_variance=True)
        return res, res.counterfactual_means(groups)

    t_inc, (inc, cm_inc) = best_time(incremental, budget=2.0, max_reps=15, min_reps=5)
    t_re, (ref, cm_ref) = best_time(resolve, budget=2.0, max_reps=5, min_reps=2)
    scale = float(np.abs(ref.x_a).max())
    err = max(rel_err(inc.x_a, ref.x_a, scale),
              rel_err(inc.variance, ref.variance, float((ref.sigma ** 2).max())),
              rel_err(cm_inc, cm_ref, scale))
    return dict(v0=v0, n=n, grid=f'{h}x{w}', m=m, k=inc.obs_cells.size, t_inc=t_inc, t_re=t_re,
                mem_inc=traced_peak_mib(incremental), mem_re=traced_peak_mib(resolve),
                state=prev._chol.nbytes / 2 ** 20, err=err, fallbacks=seq.refactored)


def slot_table(quick):
    h, w = SLOT_GRID_QUICK if quick else SLOT_GRID
    print(f'\nper slot: {h}x{w} grid of {RES:g} m cells, delta={SLOT_DELTA}/m, alpha={ALPHA}, '
          f'{SLOT_DRONES} drones, the slot that brings the readings to {SLOT_READINGS}; 1 BLAS '
          'thread, best of repeats')
    header = (f"{'case':>13} {'n':>6} {'m':>5} {'k':>5} | {'sequential':>10} {'re-solve':>9} "
              f"{'ratio':>6} | {'peak MiB seq':>12} {'re-solve':>8} {'state':>6} | "
              f"{'max rel err':>11}")
    print_head(header)
    rows = []
    for label, v0, flight in SLOT_CASES:
        r = slot_row(h, w, v0, flight)
        rows.append(r)
        print(f"{label:>13} {r['n']:>6} {r['m']:>5} {r['k']:>5} | {r['t_inc'] * 1e3:10.2f} "
              f"{r['t_re'] * 1e3:9.2f} {r['t_re'] / r['t_inc']:5.1f}x | {r['mem_inc']:12.1f} "
              f"{r['mem_re']:8.1f} {r['state']:6.1f} | {r['err']:11.1e}", flush=True)
        assert r['fallbacks'] == 0, 'the sequential path fell back to re-solving'
    print('columns: ms per slot: sequential = SequentialBlue.extend (x_a and variance) + the '
          f'{SLOT_DRONES} counterfactual means; re-solve = blue_analysis of all m readings with '
          'compute_variance=True + the same means (today\'s per-slot cost); k = distinct cells '
          'observed; peak MiB = tracemalloc peak of one slot; state = the Cholesky factor '
          'carried between slots; max rel err = sequential vs re-solve (x_a and means relative '
          'to max|x_a|, variance to max sigma^2).')
    return rows


def _proc_status_kib(field):
    with open('/proc/self/status') as fh:
        for line in fh:
            if line.startswith(field + ':'):
                return int(line.split()[1])
    raise KeyError(field)


def memory_probe(n, m):
    """Peak memory of one n = 1e6 analysis, in a fresh process (prints JSON).

    RSS: peak resident set during the call minus the resident set before it. Linux's
    ru_maxrss survives fork + exec (the child would report the parent's dense-B peak), so
    we reset the per-process high-water mark (/proc/self/clear_refs = 5) and read VmHWM;
    elsewhere we fall back to the ru_maxrss delta."""
    x_b, cells, y, coords, groups = make_problem(n, m)
    call = dict(x_b=x_b, cells=cells, y=y, coords=coords, alpha=ALPHA, delta=DELTA, v0=V0)
    out = {}
    try:
        with open('/proc/self/clear_refs', 'w') as fh:
            fh.write('5')
        before, how = _proc_status_kib('VmRSS'), 'VmHWM'
    except OSError:
        before, how = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, 'ru_maxrss'
    blue_analysis(**call, compute_variance=True, groups=groups)
    after = (_proc_status_kib('VmHWM') if how == 'VmHWM'
             else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
    out['rss_delta_mib'] = (after - before) / 1024
    out['rss_how'] = how
    for label, kw in (('x_a', {}), ('x_a+variance', dict(compute_variance=True)),
                      ('x_a+variance+10 counterfactuals',
                       dict(compute_variance=True, groups=groups))):
        tracemalloc.start()
        blue_analysis(**call, **kw)
        out[f'tracemalloc_peak_mib[{label}]'] = tracemalloc.get_traced_memory()[1] / 2 ** 20
        tracemalloc.stop()
    print(json.dumps(out))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--quick', action='store_true', help='n <= 10000 subset (CI)')
    ap.add_argument('--slot', action='store_true',
                    help='only the per-slot table (sequential vs re-solve)')
    ap.add_argument('--mem-probe', nargs=2, type=int, metavar=('N', 'M'), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if threadpool_limits is not None:
        threadpool_limits(1)
    if args.mem_probe:
        memory_probe(*args.mem_probe)
        return 0

    if args.slot:
        slot_targets(slot_table(args.quick))
        return 0
    ns, ms = (QUICK_N, QUICK_M) if args.quick else (FULL_N, FULL_M)
    print(f"bench_blue {'--quick (reduced subset, n <= 10000)' if args.quick else '(full)'}: "
          f'1 BLAS thread, alpha={ALPHA}, delta={DELTA}/m, v0={V0}, {RES:g} m grid, '
          f'{N_DRONES} counterfactual groups; times in ms, best of repeats')
    header = (f"{'n':>8} {'grid':>10} {'m':>4} | {'x_a':>9} {'x_a+var':>9} | "
              f"{'sk mean':>9} {'sk +std':>9} {'dense':>9} | {'sk/x_a':>7} {'sk+std/var':>10} | "
              f"{'cf extra':>8} {'cf sep':>7} {'cf mean':>8} | {'max rel err':>11}")
    print_head(header)
    rows = []
    for n in ns:
        for m in ms:
            r = run_row(n, m, args.quick)
            rows.append(r)
            sp = f"{r['t_sk'] / r['t_xa']:7.1f}" if r['t_sk'] else f"{'-':>7}"
            sp2 = f"{r['t_sk_std'] / r['t_var']:10.1f}" if r['t_sk_std'] else f"{'-':>10}"
            err = f"{r['err']:11.1e}" if r['err'] is not None else f"{'-':>11}"
            mm = f'{m}' if r['k'] == m else f"{r['k']}*"
            print(f"{n:>8} {r['grid']:>10} {mm:>4} | {fmt_ms(r['t_xa'])} {fmt_ms(r['t_var'])} | "
                  f"{fmt_ms(r['t_sk'])} {fmt_ms(r['t_sk_std'])} {fmt_ms(r['t_dense'])} | "
                  f"{sp} {sp2} | {r['cf_extra']:7.2f}x {r['cf_sep']:6.2f}x "
                  f"{r['cf_means']:7.3f}x | {err}", flush=True)
    print('columns: x_a = blue_analysis (analysis only); x_a+var = with the variance map; '
          'sk = sklearn GaussianProcessRegressor fit+predict (same estimator; skipped for '
          f'n > {SKLEARN_MAX_N}); dense = textbook formula with the n x n B (n <= {DENSE_MAX_N}'
          f"{', n <= 2500 in --quick' if args.quick else ''}); cf extra = added time of "
          f'{N_DRONES} counterfactual analyses computed in the analysis pass, / x_a; cf sep = '
          'the same as a later separate call, / x_a; cf mean = the 10 counterfactual means '
          '(all the reward needs), / x_a; max rel err = largest difference from sklearn and dense '
          '(x_a relative to max|x_a|, variance relative to the max prior variance); '
          '* = m capped at n distinct cells (every cell observed).')

    targets = []
    by = {(r['n'], r['m']): r for r in rows}
    r = by.get((10000, 200))
    if r and r['t_sk']:
        targets.append((f">= 8x faster than sklearn at n=1e4, m=200 (x_a): "
                        f"{r['t_sk'] / r['t_xa']:.1f}x", r['t_sk'] / r['t_xa'] >= 8))
        targets.append((f"(variance, not a target) x_a+var vs sklearn mean+std at n=1e4, m=200: "
                        f"{r['t_sk_std'] / r['t_var']:.1f}x", None))
    worst = max(rows, key=lambda q: q['cf_extra'])
    targets.append((f"{N_DRONES} counterfactual analyses < 1.5x one analysis (in the analysis "
                    f"pass), worst row n={worst['n']} m={worst['m']}: {worst['cf_extra']:.2f}x",
                    worst['cf_extra'] < 1.5))
    worst = max(rows, key=lambda q: q['cf_sep'])
    targets.append((f"  as a separate call, worst n={worst['n']} m={worst['m']}: "
                    f"{worst['cf_sep']:.2f}x", worst['cf_sep'] < 1.5))
    worst = max(rows, key=lambda q: q['cf_means'])
    targets.append((f"  counterfactual means only, worst n={worst['n']} m={worst['m']}: "
                    f"{worst['cf_means']:.3f}x", worst['cf_means'] < 1.5))
    r = by.get((1000000, 200))
    if r:
        targets.append((f"n=1e6, m=200 x_a under 1 s: {r['t_xa']:.3f} s", r['t_xa'] < 1.0))
        targets.append((f"(not a target) n=1e6, m=200 x_a+variance: {r['t_var']:.3f} s", None))
        probe = subprocess.run([sys.executable, __file__, '--mem-probe', '1000000', '200'],
                               capture_output=True, text=True, check=True)
        mem = json.loads(probe.stdout.strip().splitlines()[-1])
        for key, val in mem.items():
            if key == 'rss_how':
                continue
            if key == 'rss_delta_mib':
                targets.append((f'n=1e6, m=200 peak memory under 2 GB: peak RSS ({mem["rss_how"]}'
                                f') minus RSS before, one x_a+variance+{N_DRONES} counterfactuals '
                                f'call in a fresh process = {val:.0f} MiB', val < 2048))
            else:
                targets.append((f'  {key} = {val:.0f} MiB', val < 2048))
    targets += slot_targets(slot_table(args.quick), show=False)
    print_targets(targets)
    return 0


def slot_targets(rows, show=True):
    """The goal is for the default v0 = 0 (the paper's); v0 > 0 rows are reported beside it."""
    targets = []
    for paper in (True, False):
        worst = max((q for q in rows if (q['v0'] == 0) == paper), key=lambda q: q['t_inc'])
        size = 'n=1e4' if worst['n'] == 10000 else f"n={worst['n']} (not the target's 1e4)"
        text = (f"BLUE per slot at {size} with ~1e3 readings, v0{'=0' if paper else '>0'}"
                f"{' <= 20 ms' if paper else ' (not a target)'}: {worst['t_inc'] * 1e3:.1f} ms "
                f"(worst case, m={worst['m']} k={worst['k']}; re-solve "
                f"{worst['t_re'] * 1e3:.0f} ms, {worst['t_re'] / worst['t_inc']:.0f}x)")
        targets.append((text, worst['t_inc'] <= 0.020 if paper else None))
    if show:
        print_targets(targets)
    return targets


def print_head(header):
    print(header)
    print('-' * len(header))


def print_targets(targets):
    print('\ntargets:')
    for text, ok in targets:
        mark = '   ' if ok is None else ('ok ' if ok else 'MISS')
        print(f'  [{mark}] {text}')


if __name__ == '__main__':
    sys.exit(main())
