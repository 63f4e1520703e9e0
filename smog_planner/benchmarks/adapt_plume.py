"""Adapting to a changed plume: online training from a checkpoint trained on the old plume,
against training from scratch and against the frozen checkpoint, on the new plume.

    python smog_planner/benchmarks/adapt_plume.py [--source-steps 20000] [--steps 4000]
    python smog_planner/benchmarks/adapt_plume.py --preset cells --budget 500 --steps 6000
    python smog_planner/benchmarks/adapt_plume.py --quick     # CI size

Old plume: the FFT07 surrogate (wind from 240 deg); new plume: the same releases under a
wind from --wind (default 300 deg), background made from it as for any mission. With the
paper's network (--preset quick, 3 x 500 m) the source checkpoint is trained here (learner
seed 0) unless --source FILE is given. With --preset cells (DA-IQL-Cells) the source is the
shipped checkpoint, trained on the family's training plumes with 3 x 2000 m; on its own
mission every arm maps the new plume almost perfectly (MAE(x_a) ~1e-4 ppm), which measures
nothing, so its run flies the shorter --budget 500. On
the new plume, per learner seed 1..--seeds: 'online' = online training from the source
checkpoint (Learner.from_checkpoint: its weights and optimiser, an empty replay buffer),
'scratch' = training from fresh weights, 'frozen' = the source checkpoint flown greedily
(the online arm's step-0 evaluation). The in-process trainer is the same computation as
policy mode train over ROS 2 (tests/test_online_training.py), so these curves are what a
mission measures: `make mission ARGS="mode:=train scenario:=fft07:wind_from=300
init_checkpoint:=FILE ..."`. Writes adapt.csv, adapt.md and adapt.png in --out.
"""
import argparse
import dataclasses
import os
import tempfile

import numpy as np

from smog_common.atomic import write_atomic
from smog_planner.learning.c51 import BatchedC51
from smog_planner.learning.train import Trainer
from smog_planner.learning.train_config import preset
from smog_planner.learning.train_files import read_metrics

N = 3
BUDGET = {name: float(preset(name).mission.budgets) for name in ('quick', 'cells')}  # m/drone
SHIPPED = os.path.join(os.path.dirname(__file__), '..', 'checkpoints', 'da-iql-cells-3x2000.pt')


def run(out, steps, seed, every, episodes, scenario='', init='', name='quick', budget=None):
    """(steps of this run, eval MAE) of one training run; a run from a checkpoint goes on
    counting from the checkpoint's steps, so its curve is shifted back to start at 0."""
    start = BatchedC51.load(init).env_step if init else 0
    mission = dataclasses.replace(preset(name).mission, n_drones=N,
                                  budgets=budget or BUDGET[name], seed=0)
    cfg = preset(name, mission=mission, seed=seed, total_steps=start + steps,
                 eval_every=every, eval_episodes=episodes, baselines=False,
                 checkpoint_every=10 ** 9, out=out, scenario=scenario, init_checkpoint=init)
    Trainer.fresh(cfg, overwrite=True, log=lambda s: None).run()
    rows = read_metrics(os.path.join(out, 'metrics.csv'))
    return (np.array([r['step'] for r in rows]) - start,
            np.array([r['eval_mae_mean'] for r in rows]))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--preset', choices=sorted(BUDGET), default='quick',
                    help='the learner: the paper network (quick) or DA-IQL-Cells (cells)')
    ap.add_argument('--budget', type=float, default=0.0,
                    help=f'm per drone (default: the preset\'s, {BUDGET})')
    ap.add_argument('--source', default='', help='checkpoint trained on the old plume '
                    '(--preset cells: the shipped checkpoint)')
    ap.add_argument('--source-steps', type=int, default=20000)
    ap.add_argument('--steps', type=int, default=4000)
    ap.add_argument('--eval-every', type=int, default=500)
    ap.add_argument('--eval-episodes', type=int, default=10)
    ap.add_argument('--seeds', type=int, default=3)
    ap.add_argument('--wind', type=float, default=300.0)
    ap.add_argument('--out', default='', help='default docs/results/adapt-plume[-cells]')
    ap.add_argument('--quick', action='store_true', help='tiny sizes (CI)')
    a = ap.parse_args(argv)
    if a.quick:
        a.source_steps, a.steps, a.eval_every, a.eval_episodes, a.seeds = 300, 200, 100, 2, 1
    label = ('quick' if a.quick else 'full') + ('' if a.preset == 'quick' else f', {a.preset}')
    new = f'fft07:wind_from={a.wind:g}'
    work = tempfile.mkdtemp(prefix='adapt_plume_')
    a.out = a.out or 'docs/results/adapt-plume' + ('' if a.preset == 'quick' else '-' + a.preset)
    os.makedirs(a.out, exist_ok=True)
    source = a.source or (SHIPPED if a.preset == 'cells' else '')
    if not source:
        print(f'adapt_plume ({label}): training the source checkpoint on the old plume, '
              f'{a.source_steps} steps ...', flush=True)
        run(os.path.join(work, 'source'), a.source_steps, 0, a.source_steps, a.eval_episodes)
        source = os.path.join(work, 'source', 'checkpoint.pt')
    arms = {'online': [], 'scratch': []}
    for seed in range(1, a.seeds + 1):
        for arm in arms:
            print(f'adapt_plume ({label}): {arm}, learner seed {seed} ...', flush=True)
            arms[arm].append(run(os.path.join(work, f'{arm}{seed}'), a.steps, seed,
                                 a.eval_every, a.eval_episodes, new,
                                 source if arm == 'online' else '', a.preset, a.budget))
    steps = arms['scratch'][0][0]
    curves = {arm: np.array([np.interp(steps, s, m) for s, m in runs])
              for arm, runs in arms.items()}
    frozen = curves['online'][:, 0]          # the source checkpoint, greedy, on the new plume
    lines = ['step,online_mean,online_std,scratch_mean,scratch_std,frozen_mean']
    for k, s in enumerate(steps):
        lines.append(f'{s:.0f},{curves["online"][:, k].mean():.6g},'
                     f'{curves["online"][:, k].std():.6g},{curves["scratch"][:, k].mean():.6g},'
                     f'{curves["scratch"][:, k].std():.6g},{frozen.mean():.6g}')
    write_atomic(os.path.join(a.out, 'adapt.csv'), '\n'.join(lines) + '\n')

    def first_below(c, level):
        hit = np.flatnonzero(c.mean(0) <= level)
        return f'{steps[hit[0]]:.0f}' if hit.size else f'not within {steps[-1]:.0f}'
    target = curves['scratch'].mean(0)[-1]
    auc = {arm: float(np.trapezoid(c.mean(0), steps) / (steps[-1] - steps[0]))
           for arm, c in curves.items()}
    if a.preset == 'cells' and not a.source:
        old = 'the training plumes of the family'
        origin = f'the shipped {os.path.basename(SHIPPED)}'
    else:
        old = 'FFT07 surrogate, wind from 240 deg'
        origin = a.source or f'trained here, {a.source_steps} steps on the old plume'
    summary = (
        f'# Adapting to a changed plume ({label})\n\n'
        f'Old plume: {old}; new: FFT07 surrogate, wind from {a.wind:g} deg. {N} drones, '
        f'{a.preset} preset, {a.budget or BUDGET[a.preset]:g} m. Source checkpoint: {origin}. '
        f'Learner seeds 1..{a.seeds}; greedy evaluation on {a.eval_episodes} held-out episodes '
        f'every {a.eval_every} steps; MAE(x_a) in ppm, mean +- std over seeds.\n\n'
        f'| arm | step 0 | step {steps[len(steps) // 2]:.0f} | step {steps[-1]:.0f} | '
        f'mean over the run | reaches scratch\'s final MAE at |\n|---|---|---|---|---|---|\n'
        + ''.join(
            f'| {arm} | {c[:, 0].mean():.4g} | {c[:, len(steps) // 2].mean():.4g} +- '
            f'{c[:, len(steps) // 2].std():.2g} | {c[:, -1].mean():.4g} +- {c[:, -1].std():.2g} '
            f'| {auc[arm]:.4g} | {first_below(c, target)} |\n' for arm, c in curves.items())
        + f'| frozen | {frozen.mean():.4g} | {frozen.mean():.4g} | {frozen.mean():.4g} | '
          f'{frozen.mean():.4g} | - |\n\n'
        f'Command: `python smog_planner/benchmarks/adapt_plume.py'
        f'{" --quick" if a.quick else ""}'
        f'{"" if a.preset == "quick" else " --preset " + a.preset}'
        f'{f" --budget {a.budget:g}" if a.budget else ""}'
        f'{f" --steps {a.steps}" if a.steps != 4000 and not a.quick else ""}`\n')
    write_atomic(os.path.join(a.out, 'adapt.md'), summary)

    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 4))
    for arm, c in curves.items():
        mu, sd = c.mean(0), c.std(0)
        ax.plot(steps, mu, '-o', ms=3, label=f'{arm} (mean over {a.seeds} seeds)')
        ax.fill_between(steps, mu - sd, mu + sd, alpha=0.2)
    ax.axhline(frozen.mean(), color='k', ls=':', label='frozen source checkpoint')
    ax.set_xlabel('training steps on the new plume')
    ax.set_ylabel('eval MAE(x_a) (ppm)')
    ax.set_title(f'Adapting to FFT07 under a wind from {a.wind:g} deg ({label})', fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    write_atomic(os.path.join(a.out, 'adapt.png'), lambda f: fig.savefig(f, dpi=110, format='png'))
    print(summary)


if __name__ == '__main__':
    main()
