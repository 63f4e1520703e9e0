"""The paper's experiments, and a benchmark that tells planners apart, one command each.

    python -m smog_planner.experiments table   --preset quick  # paper Table II + our planners
    python -m smog_planner.experiments budgets --preset quick  # paper Fig. 4 (2 drones)
    python -m smog_planner.experiments curves  --preset quick  # paper Fig. 3 (1 and 2 drones)
    python -m smog_planner.experiments hard    --preset quick  # tight budgets, noisy sensor,
                                                               # training vs held-out plumes
    python -m smog_planner.experiments ablations --preset quick  # what makes DA-IQL-Cells
    python -m smog_planner.experiments planners --preset quick  # the planners, paired, on
                                                  # missions that do not saturate
    python -m smog_planner.experiments shipped --preset quick  # the committed checkpoint
    python -m smog_planner.experiments distill --preset quick  # the rollout distilled:
                                                  # DAgger vs cloning, soft vs one-hot
    ... --preset paper (the paper's protocol: 1e5 steps, 5 runs)   --out DIR
    ... --workers N (local processes)  |  --ray ADDRESS (a Ray cluster; 'local' starts one)
    ... --grid 50x40 --resolution 25  (every setting on that grid: its name ends in
        -grid50x40r25, its plumes and backgrounds are made on it)

Each command writes into --out (default runs/experiments/<command>-<preset>): results.csv
(one row per method, setting, plume set and seed), summary.csv and summary.md (means with
95 % Student-t CIs over seeds), PNG plots, and per training job runs/<job>/ (metrics.csv,
checkpoint.pt, TensorBoard events in tb/). Jobs are keyed by (method, setting, seed) under
jobs/ (sweep.py): a rerun of an interrupted command runs only what is missing.

The protocol, where the paper leaves it open:
* "seed" s is one replicate: a training run with learner seed s (learned methods) and an
  evaluation block of `eval_episodes` episodes whose start cells come from env.reset(seed=
  EVAL_SEED0 + 100 s + j), a stream the training episodes never draw from (held-out start
  cells). CIs are over seeds, of each seed's mean over its block.
* Plume sets: 'fft07' (the paper's map) or, for a family setting, episode j of seed s flies
  training plume (s E + j) mod 200 and held-out plume (s E + j) mod 50 (family.py),
  reported separately. Learned methods train on the training plumes only.
* Metrics per episode: MAE(x_a) / MAE(x_b) (`ratio`), and MAE(x_a), MAE(x_b) in ppm, and
  the planner's decision time per slot (the whole team's, ms, on the machine that ran it).
* Paired: every method flies the same episodes (plume, start cells, sensor noise: each
  episode's reset seed draws its own), so paired.csv gives, over all episodes of all seeds,
  the mean difference of the ratio to REFERENCE with its 95 % t-CI and the share of
  episodes won: the comparison that resolves 0.01 (`planners`: 100+ episodes per cell).
* Sensor noise: NOISE_PPM = 1.0 ppm, the 1-sigma reading of a portable photoionization
  detector whose datasheet accuracy is "+-2 ppm or 10 % of reading" (RAE Systems MiniRAE
  3000, 0-2000 ppm isobutylene-equivalent, taken as 2 sigma); BLUE's v0 is its square. The
  paper's case is noiseless (v0 = 0).
* Methods: the paper's (DA/GT x Diff/Equal, random) with its C51 (Table I) and our
  planners (lawnmower, greedy_variance, greedy_variance_per_m, rollout_variance: the last
  looking ahead, rollout.py), plus DA-IQL-DiffBounded, the
  bounded reading of eq. 6 (credit.difference_contributions), and the improved learner
  DA-IQL-Cells (features.py, train_config.CELLS_C51) with its ablations (`ablations`):
  the literal eq. 6, no reward normalisation, no training (the initial network on the
  features), and the paper's network and input with the improved schedule; DA-IQL-Distill,
  that network distilled from rollout_variance with DAgger (learning/distill.py,
  preset.distill_episodes episodes on the training plumes, reset seeds of their own), and
  its variants (`distill`): behaviour cloning alone, one-hot targets.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Sequence
from typing import Any

from smog_common.grid import Grid
from smog_common.mission import MissionConfig, grid_size
from smog_drone_sim.family import family_plume, family_seeds
from smog_drone_sim.plume import fft07_surrogate

from ..env import SmogParallelEnv
from ..planners.policies import LearnedPolicy, make_policy, run_episode
from . import sweep
from .config import (
    COMMANDS,
    DISTILLED,
    EXPERIMENT_PRESETS,
    LEARNED,
    SHIPPED,
    Learned,
    Preset,
    Setting,
    episodes_per_seed,
    grid_tag,
    seeds_of,
    settings_of,
)
from .report import write_experiment_report

EVAL_SEED0 = 10_000   # evaluation blocks reset from here on: start cells training never draws


# ------------------------------------------------------------------------------ one job
def _episodes(setting: Setting, seed: int, count: int):
    """(reset seed, {plume set: scenario}) of the evaluation block of a seed."""
    out, grid = [], setting.mission().grid
    for j in range(count):
        k = seed * count + j
        sc = ({'fft07': fft07_surrogate(grid=grid)} if setting.plumes == 'fft07' else
              {'train': family_plume('train', k % len(family_seeds('train')), grid),
               'heldout': family_plume('heldout', k % len(family_seeds('heldout')), grid)})
        out.append((EVAL_SEED0 + 100 * seed + j, sc))
    return out


def evaluate_policy(policy, setting: Setting, seed: int, count: int) -> dict[str, Any]:
    """{plume set: {ratio, mae_a, mae_b, decide_ms: lists over the block's episodes}}."""
    env = SmogParallelEnv(setting.mission())
    res: dict[str, dict[str, list]] = {p: {'ratio': [], 'mae_a': [], 'mae_b': [],
                                            'decide_ms': []} for p in setting.plume_sets}
    for reset_seed, scenarios in _episodes(setting, seed, count):
        for pset, sc in scenarios.items():
            m = run_episode(env, policy, seed=reset_seed, options={'scenario': sc})
            if m['illegal_actions']:
                raise RuntimeError(f'{policy.name} made {m["illegal_actions"]} illegal moves')
            r = res[pset]
            r['mae_a'].append(m['mae_analysis'])
            r['mae_b'].append(m['mae_background'])
            r['ratio'].append(m['mae_analysis'] / m['mae_background'])
            r['decide_ms'].append(m['decide_ms'])
    return res


def run_job(job: sweep.Job) -> dict[str, Any]:
    """One (method, setting, seed): train if the method learns, then evaluate."""
    p = job.params
    setting = Setting(**p['setting'])
    out: dict[str, Any] = {}
    if job.method in LEARNED:
        net, out['training'] = _train(job, setting, LEARNED[job.method])
        policy = LearnedPolicy(net)
    elif job.method in DISTILLED:
        net, out['training'] = _distil(job, setting)
        policy = LearnedPolicy(net)
    elif job.method == 'shipped':
        from ..learning.c51 import BatchedC51
        net = BatchedC51.load(p['checkpoint'])
        net.fit_grid(setting.mission().grid, p['checkpoint'])   # a cell-feature one flies any
        policy = LearnedPolicy(net)
    else:
        m = setting.mission()
        kw = ({'seed': job.seed} if job.method in ('random', 'lawnmower') else
              {'alpha': m.alpha, 'delta': m.delta, 'v0': m.v0})
        policy = make_policy(job.method, **kw)
    out['eval'] = evaluate_policy(policy, setting, job.seed, p['eval_episodes'])
    return out


def _train(job: sweep.Job, setting: Setting, method: Learned):
    from torch.utils.tensorboard import SummaryWriter

    from ..learning.c51 import BatchedC51
    from ..learning.train import train
    from ..learning.train_config import TrainConfig
    from ..learning.train_files import read_metrics

    p = job.params
    run_dir = os.path.join(p['out'], 'runs', job.key)
    cfg = TrainConfig(mission=setting.mission(method.scheme),
                      total_steps=p['steps'], c51=p['c51'],
                      reward_norm=method.reward_norm,
                      eval_every=p.get('eval_every') or max(p['steps'], 1),
                      eval_episodes=p['train_eval_episodes'],
                      checkpoint_every=max(p['steps'] // 4, 1), baselines=False,
                      out=run_dir, seed=job.seed, preset=p['preset'],
                      scenario='plume:train' if setting.plumes == 'family' else '')
    os.makedirs(run_dir, exist_ok=True)
    with open(os.path.join(run_dir, 'train.log'), 'a') as logf:
        def log(s):
            logf.write(s + '\n')
            logf.flush()
        resume = os.path.exists(os.path.join(run_dir, 'trainer_state.json'))
        summary = train(cfg, resume=resume, overwrite=not resume, log=log)
    rows = read_metrics(os.path.join(run_dir, 'metrics.csv'))
    tb = SummaryWriter(os.path.join(run_dir, 'tb'))
    for r in rows:
        for k in ('eval_mae_mean', 'loss', 'mean_return', 'epsilon'):
            if math.isfinite(r[k]):
                tb.add_scalar(k.replace('_', '/', 1), r[k], int(r['step']))
    tb.close()
    curve = {'step': [int(r['step']) for r in rows],
             'eval_mae_mean': [r['eval_mae_mean'] for r in rows]}
    return (BatchedC51.load(summary['checkpoint']),
            {'wall_s': summary['wall_time_s'], 'updates': summary['train_steps'],
             'curve': curve})


def _distil(job: sweep.Job, setting: Setting):
    from ..learning.distill import DistillConfig, distil

    run_dir = os.path.join(job.params['out'], 'runs', job.key)
    os.makedirs(run_dir, exist_ok=True)
    with open(os.path.join(run_dir, 'distill.log'), 'w') as logf:
        def log(s):
            logf.write(s + '\n')
            logf.flush()
        # the cell learner's reward scheme: what a DA fine-tune from the checkpoint trains on
        net, summary = distil(setting.mission(LEARNED['DA-IQL-Cells'].scheme),
                              'plume:train' if setting.plumes == 'family' else '',
                              DistillConfig(**job.params['distill']), job.seed, log)
    net.save(os.path.join(run_dir, 'checkpoint.pt'))
    return net, summary


# ------------------------------------------------------------------------------ a command
def jobs_for(command: str, preset: Preset, out: str, grid: Grid | None = None
             ) -> list[sweep.Job]:
    methods = COMMANDS[command][1]
    jobs = []
    for s in settings_of(command, grid):
        for m in methods:
            params = {'setting': s.params(),
                      'eval_episodes': episodes_per_seed(command, preset)}
            if m == 'shipped':
                params['checkpoint'] = SHIPPED
            if m in LEARNED:
                params.update(steps=LEARNED[m].steps(preset), c51=LEARNED[m].c51_overrides(preset),
                              preset=preset.name,
                              out=os.path.abspath(out), train_eval_episodes=preset.eval_episodes,
                              eval_every=preset.eval_every if command == 'curves' else 0)
            if m in DISTILLED:
                params.update(distill=DISTILLED[m].overrides(preset), out=os.path.abspath(out))
            for seed in range(seeds_of(command, preset)):
                jobs.append(sweep.Job(m, s.name, seed, params))
    return jobs


def run_command(command: str, preset: str | Preset, out: str | None = None, workers=None,
                ray_address: str | None = None, log=print, grid: Grid | None = None
                ) -> dict[str, str]:
    """Run (or resume) one command's jobs and write its report; returns the files written.
    preset: a name of EXPERIMENT_PRESETS or a Preset. grid: the missions' grid (default: the
    paper's)."""
    if command not in COMMANDS:
        raise ValueError(f'unknown experiment {command!r}; choose one of {sorted(COMMANDS)}')
    if not isinstance(preset, Preset):
        if preset not in EXPERIMENT_PRESETS:
            raise ValueError(f'unknown preset {preset!r}; '
                             f'choose one of {sorted(EXPERIMENT_PRESETS)}')
        preset = EXPERIMENT_PRESETS[preset]
    preset_name = preset.name
    out = out or os.path.join('runs', 'experiments', f'{command}-{preset_name}{grid_tag(grid)}')
    os.makedirs(out, exist_ok=True)
    jobs = jobs_for(command, preset, out, grid)
    log(f'[experiments] {command}, preset {preset_name} ({seeds_of(command, preset)} seeds, '
        f'{preset.steps} / {preset.cells_steps} training steps, '
        f'{episodes_per_seed(command, preset)} '
        f'evaluation episodes per seed): '
        f'{len(jobs)} jobs into {out}')
    records = sweep.run_jobs(run_job, jobs, out, workers=workers, ray_address=ray_address,
                             log=log)
    return write_experiment_report(command, preset, out, records, settings_of(command, grid))


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='python -m smog_planner.experiments',
                                 description=__doc__.split('\n\n')[0])
    ap.add_argument('command', choices=sorted(COMMANDS))
    ap.add_argument('--preset', choices=sorted(EXPERIMENT_PRESETS), default='quick')
    ap.add_argument('--cells-steps', type=int, help="training steps of DA-IQL-Cells and its "
                    "ablations instead of the preset's (the preset is then named "
                    "<preset>-cells<N> in every output)")
    ap.add_argument('--out', help='output folder (default runs/experiments/<command>-<preset>)')
    ap.add_argument('--workers', type=int, help='local worker processes (default: one per core; '
                    '0 runs in this process)')
    ap.add_argument('--ray', metavar='ADDRESS', help="run the jobs on a Ray cluster ('local' "
                    "starts one on this machine)")
    ap.add_argument('--grid', type=grid_size, metavar='WIDTHxHEIGHT',
                    help='every mission on this grid of cells (default 10x10); the settings\' '
                    'names then end in -grid<W>x<H>r<resolution>')
    ap.add_argument('--resolution', type=float, help='m between cell centres (default 50)')
    a = ap.parse_args(argv)
    preset = EXPERIMENT_PRESETS[a.preset]
    if a.cells_steps is not None:
        if a.cells_steps < 0:
            ap.error('--cells-steps must be >= 0')
        preset = preset.replace(name=f'{preset.name}-cells{a.cells_steps}',
                                cells_steps=a.cells_steps)
    try:
        default = MissionConfig()
        width, height = a.grid or (default.grid_width, default.grid_height)
        grid = MissionConfig(grid_width=width, grid_height=height,
                             resolution=default.resolution if a.resolution is None
                             else a.resolution).grid
        files = run_command(a.command, preset, a.out, a.workers, a.ray, grid=grid)
    except (ValueError, RuntimeError) as e:
        print(f'experiments: {e}', file=sys.stderr)
        return 2
    for k, v in files.items():
        print(f'[experiments] {k}: {v}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
