"""Online training over ROS 2 against the in-process trainer's band over seeds, on a long run.

    python smog_bringup/benchmarks/online_band.py [--steps 20000] [--seeds 5] [--out DIR]
    python smog_bringup/benchmarks/online_band.py --quick      # 600 steps, 2 seeds (CI size)

The ROS run (policy mode train, learner seed 0) and the in-process runs (learner seeds
1 .. seeds: independent of the ROS run, which equals in-process seed 0 exactly) share the
mission (3 drones, quick preset, 500 m, background seed 0) and the evaluation protocol
(greedy, 10 held-out episodes every 1000 steps). Writes band.csv, band.png and band.md
in --out: each ROS evaluation against the in-process runs' min..max and mean +- 2 std,
interpolated at its step.
"""
import argparse
import csv
import os
import tempfile

import numpy as np

from smog_bringup.runner import fly_benchmark_mission, isolate_ros_graph
from smog_common.atomic import write_atomic
from smog_common.mission import MissionConfig

N, BUDGET = 3, 500.0


def ros_curve(steps, eval_every, eval_episodes, run_dir):
    fly_benchmark_mission({'n_drones': N, 'mode': 'train', 'seed': 0, 'budget': BUDGET,
                           'steps': steps, 'eval_every': eval_every,
                           'eval_episodes': eval_episodes, 'run_dir': run_dir,
                           'preset': 'quick', 'checkpoint_every': 5000, 'views': 'false'},
                          timeout=6 * 3600, what='online_band')
    with open(os.path.join(run_dir, 'curve.csv')) as f:
        rows = list(csv.DictReader(f))
    return np.array([float(r['step']) for r in rows]), \
        np.array([float(r['eval_mae_mean']) for r in rows])


def offline_curve(seed, steps, eval_every, eval_episodes, out):
    from smog_planner.learning.train import Trainer
    from smog_planner.learning.train_config import preset
    from smog_planner.learning.train_files import read_metrics
    cfg = preset('quick', mission=MissionConfig(n_drones=N, budgets=BUDGET, seed=0), seed=seed,
                 total_steps=steps, eval_every=eval_every, eval_episodes=eval_episodes,
                 baselines=False, checkpoint_every=10 ** 9, out=out)
    trainer = Trainer.fresh(cfg, overwrite=True, log=lambda s: None)
    trainer.run()
    rows = read_metrics(os.path.join(out, 'metrics.csv'))
    return np.array([r['step'] for r in rows]), np.array([r['eval_mae_mean'] for r in rows])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--steps', type=int, default=20000)
    ap.add_argument('--seeds', type=int, default=5)
    ap.add_argument('--eval-every', type=int, default=1000)
    ap.add_argument('--eval-episodes', type=int, default=10)
    ap.add_argument('--out', default='docs/results/online-band')
    ap.add_argument('--quick', action='store_true', help='600 steps, 2 seeds (CI size)')
    a = ap.parse_args(argv)
    steps, seeds, every = (600, 2, 200) if a.quick else (a.steps, a.seeds, a.eval_every)
    label = 'quick' if a.quick else 'full'
    os.makedirs(a.out, exist_ok=True)
    isolate_ros_graph(os.environ)
    work = tempfile.mkdtemp(prefix='online_band_')
    print(f'online_band ({label}): ROS online training, {steps} steps ...', flush=True)
    ros_s, ros_m = ros_curve(steps, every, a.eval_episodes, os.path.join(work, 'ros'))
    curves = []
    for seed in range(1, seeds + 1):
        print(f'online_band ({label}): in-process trainer, learner seed {seed} ...', flush=True)
        curves.append(offline_curve(seed, int(ros_s[-1]), every, a.eval_episodes,
                                    os.path.join(work, f'seed{seed}')))
    band = np.array([np.interp(ros_s, s, m) for s, m in curves])   # (seeds, ROS points)
    lo, hi, mu, sd = band.min(0), band.max(0), band.mean(0), band.std(0)
    inside = (ros_m >= lo) & (ros_m <= hi)
    within2 = np.abs(ros_m - mu) <= 2 * sd

    lines = ['step,ros_eval_mae,offline_min,offline_max,offline_mean,offline_std']
    lines += [f'{s:.0f},{m:.6g},{a_:.6g},{b:.6g},{c:.6g},{d:.6g}'
              for s, m, a_, b, c, d in zip(ros_s, ros_m, lo, hi, mu, sd)]
    write_atomic(os.path.join(a.out, 'band.csv'), '\n'.join(lines) + '\n')
    summary = (f'# Online training over ROS 2 vs the in-process band ({label})\n\n'
               f'3 drones, quick preset, {BUDGET:g} m, background seed 0; evaluation: greedy, '
               f'{a.eval_episodes} held-out episodes every {every} steps.\n'
               f'ROS: learner seed 0, {int(ros_s[-1])} steps. In-process: learner seeds '
               f'1..{seeds}.\n\n'
               f'- ROS evaluations inside the in-process min..max: {inside.sum()} of '
               f'{inside.size}\n'
               f'- within mean +- 2 std: {within2.sum()} of {within2.size}\n'
               f'- final MAE(x_a): ROS {ros_m[-1]:.4g} ppm; in-process {mu[-1]:.4g} +- '
               f'{sd[-1]:.3g} ppm (min {lo[-1]:.4g}, max {hi[-1]:.4g})\n\n'
               f'Command: `python smog_bringup/benchmarks/online_band.py'
               f'{" --quick" if a.quick else f" --steps {steps} --seeds {seeds}"}`\n')
    write_atomic(os.path.join(a.out, 'band.md'), summary)

    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.fill_between(ros_s, lo, hi, alpha=0.2, label=f'in-process, seeds 1..{seeds}: min..max')
    ax.plot(ros_s, mu, '--', label='in-process mean')
    ax.plot(ros_s, ros_m, '-o', ms=3, label='online over ROS 2 (seed 0)')
    ax.set_xlabel('training step')
    ax.set_ylabel('eval MAE(x_a) (ppm)')
    ax.set_title(f'Online over ROS 2 vs in-process trainer ({label})', fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    write_atomic(os.path.join(a.out, 'band.png'), lambda f: fig.savefig(f, dpi=110, format='png'))
    print(summary)


if __name__ == '__main__':
    main()
