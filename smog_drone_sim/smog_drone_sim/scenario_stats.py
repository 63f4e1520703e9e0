"""scenario_stats: statistics of a scenario and its initial background error.

Prints min/max/mean/std of the truth and the paper's Table II row "initial mean simulation
error" MAE(x_b, x^t) for alpha 0.1/0.3/0.5/0.7 (mean over seeds) next to the paper's values,
stating delta, bias and K. --plot saves truth and x_b side by side.
"""
from __future__ import annotations

import argparse
import math
import sys

import numpy as np

from .background import (
    BIAS_MODES,
    DEFAULT_DELTA,
    PAPER_INITIAL_MAE,
    BackgroundParams,
    initial_mae,
    make_background,
)
from .plume import fft07_surrogate, load_field

ALPHAS = (0.1, 0.3, 0.5, 0.7)


def _parser():
    p = argparse.ArgumentParser(prog='scenario_stats', description=__doc__.splitlines()[0])
    p.add_argument('--field', help='scenario file (.csv x_m,y_m,ppm or .npz); default: the '
                                   'FFT07 trial-28 surrogate')
    p.add_argument('--seeds', type=int, default=20, help='seeds 0..N-1 averaged (default 20)')
    p.add_argument('--delta', type=float, default=DEFAULT_DELTA, help='correlation decay 1/m')
    p.add_argument('--bias', choices=BIAS_MODES, default=BackgroundParams().bias)
    p.add_argument('--K', type=int, default=BackgroundParams().K, help='simulations averaged')
    p.add_argument('--floor', type=float, default=0.0, help='minimum error std (ppm)')
    p.add_argument('--plot', metavar='OUT.png', help='save truth and x_b pictures')
    p.add_argument('--plot-alpha', type=float, default=BackgroundParams().alpha,
                   help='alpha of the plotted x_b')
    p.add_argument('--plot-seed', type=int, default=0)
    return p


def _row(label, values, fmt='{:8.3f}'):
    return f'{label:<34}' + ''.join(fmt.format(v) for v in values)


def report(scenario, params: BackgroundParams, seeds) -> str:
    s = scenario.stats()
    g = scenario.grid
    lines = [
        f'scenario   {scenario.name}',
        f'grid       {g.width} x {g.height} cells, {g.resolution:g} m apart, origin '
        f'({g.origin[0]:g}, {g.origin[1]:g}) m, n = {g.n}',
        f'truth x^t  min {s["min"]:.3f}  max {s["max"]:.3f}  mean {s["mean"]:.3f}  '
        f'std {s["std"]:.3f} ppm (population std)',
        '           paper, FFT07 trial 28: 0-300 ppm, std 34 ppm (mean ~14 implied by its '
        'alpha=0.1 error)',
        f'background delta = {params.delta:g} /m (w at {g.resolution:g} m = '
        f'{math.exp(-params.delta * g.resolution):.3f}), bias = {params.bias}, K = {params.K}, '
        f'floor = {params.floor:g} ppm; {len(seeds)} seeds ({seeds[0]}..{seeds[-1]})',
        '',
        _row('alpha', ALPHAS, '{:8.1f}'),
    ]
    maes = np.array([initial_mae(scenario.truth, g, BackgroundParams(
        alpha=a, delta=params.delta, bias=params.bias, K=params.K, floor=params.floor), seeds)
        for a in ALPHAS])
    paper = [PAPER_INITIAL_MAE[a] for a in ALPHAS]
    lines += [
        _row('initial mean simulation error', maes.mean(axis=1)),
        _row('  std over seeds', maes.std(axis=1)),
        _row('  5 % of seeds', np.percentile(maes, 5, axis=1)),
        _row('  95 % of seeds', np.percentile(maes, 95, axis=1)),
        _row('paper Table II', paper),
        _row('ours / paper', maes.mean(axis=1) / np.array(paper)),
        _row('sqrt(2/pi) alpha mean(x^t)',
             [math.sqrt(2 / math.pi) * a * s['mean'] for a in ALPHAS]),
    ]
    return '\n'.join(lines)


def plot(path, scenario, params: BackgroundParams, seed: int) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    g = scenario.grid
    x_b = make_background(scenario.truth, g, params, seed)
    extent = g.extent
    vmax = max(scenario.truth.max(), x_b.max())
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6), constrained_layout=True)
    panels = [(scenario.truth, 'truth $x^t$ (ppm)', 'viridis', 0, vmax),
              (x_b, f'background $x_b$ (ppm)\n{params.describe()}, seed {seed}', 'viridis',
               0, vmax),
              (x_b - scenario.truth, '$x_b - x^t$ (ppm)', 'RdBu_r', None, None)]
    for ax, (v, title, cmap, lo, hi) in zip(axes, panels):
        if lo is None:
            m = float(np.abs(v).max()) or 1.0
            lo, hi = -m, m
        im = ax.imshow(v.reshape(g.shape), origin='lower', extent=extent, cmap=cmap,
                       vmin=lo, vmax=hi, interpolation='nearest')
        for src in scenario.metadata.get('sources', []):
            ax.plot(src['x'], src['y'], 'r^', ms=7)
        ax.set_title(title, fontsize=9)
        ax.set_xlabel('x east (m)')
        ax.set_ylabel('y north (m)')
        fig.colorbar(im, ax=ax, shrink=0.85)
    fig.suptitle(scenario.name)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    if args.seeds < 1:
        print('error: --seeds must be >= 1', file=sys.stderr)
        return 2
    try:
        scenario = load_field(args.field) if args.field else fft07_surrogate()
        params = BackgroundParams(delta=args.delta, bias=args.bias, K=args.K, floor=args.floor)
    except (OSError, ValueError) as e:
        print(f'error: {e}', file=sys.stderr)
        return 2
    print(report(scenario, params, list(range(args.seeds))))
    if args.plot:
        plot(args.plot, scenario, BackgroundParams(
            alpha=args.plot_alpha, delta=args.delta, bias=args.bias, K=args.K,
            floor=args.floor), args.plot_seed)
        print(f'\nwrote {args.plot}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
