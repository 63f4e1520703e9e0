"""What an experiments command writes from its jobs' records: results.csv, summary.csv,
paired.csv (differences to the reference, episode by episode), summary.md (95 % CIs) and
the plots. Pure: reads records, writes files."""
from __future__ import annotations

import os
import subprocess
from typing import Any

import numpy as np

from smog_common.atomic import write_atomic
from smog_drone_sim.background import PAPER_INITIAL_MAE

from . import sweep
from .config import (
    COMMANDS,
    LOOKAHEAD,
    PAPER_TABLE_II,
    REFERENCE,
    Preset,
    Setting,
    episodes_per_seed,
    grid_tag,
    seeds_of,
)

PAPER_COMMANDS = ('table', 'protocol')   # their settings are the paper's Table II
VALUES = ('ratio', 'mae_a', 'mae_b', 'decide_ms', 'vs_reference')


def result_rows(records: dict[str, dict]) -> list[dict[str, Any]]:
    """One row per (method, setting, plume set, seed): the seed's block means, and
    `vs_reference`, the mean over the same episodes of (its ratio - REFERENCE's ratio): a
    paired difference, free of how hard the block's plumes and start cells are (NaN when the
    command does not run REFERENCE)."""
    rows, ratios, ref = [], [], {}
    for rec in records.values():
        job = rec['job']
        for pset, r in rec['result']['eval'].items():
            rows.append({'method': job['method'], 'setting': job['setting'], 'plumes': pset,
                         'seed': job['seed'], 'episodes': len(r['ratio']),
                         'ratio': float(np.mean(r['ratio'])), 'mae_a': float(np.mean(r['mae_a'])),
                         'mae_b': float(np.mean(r['mae_b'])),
                         # (NaN in a record from before decision times were kept)
                         'decide_ms': float(np.mean(r.get('decide_ms', np.nan)))})
            ratios.append(np.asarray(r['ratio']))
            if job['method'] == REFERENCE:
                ref[(job['setting'], pset, job['seed'])] = ratios[-1]
    for row, ratio in zip(rows, ratios):
        base = ref.get((row['setting'], row['plumes'], row['seed']))
        row['vs_reference'] = float('nan') if base is None else float(np.mean(ratio - base))
    return rows


def paired_rows(records: dict[str, dict], reference: str = REFERENCE) -> list[dict[str, Any]]:
    """One row per (setting, plume set, method) other than `reference`: over every episode
    of every seed, the difference of its ratio to the reference's on the same episode (mean,
    95 % t-CI, n) and the share of episodes with a lower ratio (`wins`; ties count half)."""
    per: dict[tuple, dict[int, np.ndarray]] = {}
    for rec in records.values():
        job = rec['job']
        for pset, r in rec['result']['eval'].items():
            per.setdefault((job['setting'], pset, job['method']), {})[job['seed']] = \
                np.asarray(r['ratio'])
    rows = []
    for (setting, pset, method), seeds in per.items():
        ref = per.get((setting, pset, reference))
        if method == reference or ref is None or set(ref) != set(seeds):
            continue
        d = np.concatenate([seeds[k] - ref[k] for k in sorted(seeds)])
        mean, lo, hi, n = sweep.mean_ci(d)
        rows.append({'reference': reference, 'setting': setting, 'plumes': pset,
                     'method': method, 'episodes': n,
                     'diff_mean': mean, 'diff_lo': lo, 'diff_hi': hi,
                     'wins': float(np.mean((d < 0) + 0.5 * (d == 0)))})
    return rows


def _commit() -> str:
    try:
        return subprocess.run(['git', 'rev-parse', '--short', 'HEAD'], capture_output=True,
                              text=True, check=True, cwd=os.path.dirname(__file__)).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return 'unknown'


def _cell(s: dict, v: str, fmt: str) -> str:
    if s['n'] < 2:
        return f'{s[v + "_mean"]:{fmt}}'
    return f'{s[v + "_mean"]:{fmt}} [{s[v + "_lo"]:{fmt}}, {s[v + "_hi"]:{fmt}}]'


def _paper_cell(method: str, alpha: float, value: str) -> str:
    """The paper's Table II number (mean +- its 95 % half-width), in ppm or as a ratio to
    its initial error."""
    if alpha not in PAPER_TABLE_II[method]:
        return '-'
    mean, half = PAPER_TABLE_II[method][alpha]
    if value == 'ratio':
        mean, half = mean / PAPER_INITIAL_MAE[alpha], half / PAPER_INITIAL_MAE[alpha]
    return f'{mean:.4f} +- {half:.4f}'


def _order(names, wanted):
    return [m for m in wanted if m in names]


def write_experiment_report(command: str, preset: Preset, out: str, records: dict[str, dict],
                            settings: list[Setting] | None = None) -> dict[str, str]:
    """settings: the command's, as its jobs flew them (default: COMMANDS', the default
    grid's)."""
    rows = [{'preset': preset.name, **r} for r in result_rows(records)]
    have = {v for v in VALUES if all(np.isfinite(r[v]) for r in rows)}
    have_ref = 'vs_reference' in have
    summary = sweep.summarise(rows, by=('preset', 'setting', 'plumes', 'method'),
                              values=tuple(v for v in VALUES if v in have))
    settings_fn, methods = COMMANDS[command]
    # paired with the cost-aware greedy, and with the look-ahead planner where it flew
    references = (REFERENCE,) + ((LOOKAHEAD,) if LOOKAHEAD in methods else ())
    paired = [{'preset': preset.name, **r} for ref in references
              for r in paired_rows(records, ref)]
    files = {'results': os.path.join(out, 'results.csv'),
             'summary_csv': os.path.join(out, 'summary.csv'),
             'paired_csv': os.path.join(out, 'paired.csv'),
             'summary_md': os.path.join(out, 'summary.md'),
             'plot': os.path.join(out, f'{command}.png')}
    sweep.write_csv(files['results'], rows)
    sweep.write_csv(files['summary_csv'], summary)
    sweep.write_csv(files['paired_csv'], paired)
    seeds = seeds_of(command, preset)
    settings = settings_fn() if settings is None else settings
    base, _, cells = preset.name.partition('-cells')
    flag = f' --cells-steps {cells}' if cells else ''
    grid = settings[0].mission().grid
    if grid_tag(grid):
        flag += f' --grid {grid.width}x{grid.height} --resolution {grid.resolution:g}'
    md = [f'# {command} ({preset.name} preset)', '',
          f'Command: `python -m smog_planner.experiments {command} --preset {base}{flag}` '
          f'at commit {_commit()}; {seeds} seeds x {episodes_per_seed(command, preset)} evaluation '
          f'episodes (held-out start cells); the paper\'s learners: {preset.steps} training '
          f'steps, C51 overrides {preset.c51 or "none (paper Table I)"}; DA-IQL-Cells and its '
          f'ablations: {preset.cells_steps} steps, train_config.CELLS_C51.' +
          (' **Quick preset: a smoke-sized run, not the paper\'s protocol.**'
           if base == 'quick' else ''), '',
          'Each cell: mean over seeds [95 % Student-t CI] of the per-seed mean over its '
          'episodes. ratio = MAE(x_a) / MAE(x_b); MAE in ppm.', '']
    by = {(s['setting'], s['plumes'], s['method']): s for s in summary}
    pairs = {(p['reference'], p['setting'], p['plumes'], p['method']): p for p in paired}
    for pset in dict.fromkeys(p for s in settings for p in s.plume_sets):
        cols = [s for s in settings if pset in s.plume_sets]
        md += [f'## Plumes: {pset}', '']
        for ref in references if paired else ():
            md += _paired_table(pairs, cols, pset, methods, ref)
        tables = [('ratio', 'MAE(x_a) / MAE(x_b)', '.4f'), ('mae_a', 'MAE(x_a) (ppm)', '.4f')]
        if have_ref:
            tables.append(('vs_reference', f'Paired difference of the ratio to {REFERENCE} on '
                           'the same episodes, per seed (negative: better than it)', '+.4f'))
        if 'decide_ms' in have:
            tables.append(('decide_ms', 'Decision time per slot, the whole team (ms, this '
                           "machine's wall clock, beside the run's other workers)", '.2f'))
        for v, title, fmt in tables:
            md += [f'### {title}', '', '| method | ' + ' | '.join(c.name for c in cols) + ' |',
                   '|---|' + '---|' * len(cols)]
            if v == 'mae_a':
                md.append('| initial error MAE(x_b) | ' + ' | '.join(
                    _cell(by[(c.name, pset, methods[0])], 'mae_b', '.3f')
                    if (c.name, pset, methods[0]) in by else '' for c in cols) + ' |')
                if command in PAPER_COMMANDS:
                    md.append('| initial error, paper Table II | ' + ' | '.join(
                        f'{PAPER_INITIAL_MAE.get(c.alpha, float("nan")):.3f}'
                        for c in cols) + ' |')
            for m in methods:
                md.append(f'| {m} | ' + ' | '.join(
                    _cell(by[(c.name, pset, m)], v, fmt) if (c.name, pset, m) in by else '-'
                    for c in cols) + ' |')
                if command in PAPER_COMMANDS and m in PAPER_TABLE_II and v in ('mae_a', 'ratio'):
                    md.append(f'| {m}, paper Table II | ' + ' | '.join(
                        _paper_cell(m, c.alpha, v) for c in cols) + ' |')
            md.append('')
    if command == 'curves':
        files['curves_csv'] = os.path.join(out, 'curves.csv')
        md += _curves(records, settings, methods, files['curves_csv'], files['plot'],
                      preset.name)
    else:
        _bars(command, summary, settings, methods, files['plot'], preset.name)
    md += [f'![{command}]({os.path.basename(files["plot"])})', '']
    write_atomic(files['summary_md'], '\n'.join(md))
    return files


def _paired_table(pairs, cols, pset, methods, reference) -> list[str]:
    md = [f'### Paired difference of the ratio to {reference}, episode by episode', '',
          'Mean over every episode of every seed [95 % t-CI] (negative: better than it), and '
          'the share of episodes with a lower ratio.', '',
          '| method | ' + ' | '.join(c.name for c in cols) + ' |', '|---|' + '---|' * len(cols)]
    for m in methods:
        if m == reference:
            continue
        cells = []
        for c in cols:
            p = pairs.get((reference, c.name, pset, m))
            cells.append('-' if p is None else
                         f'{p["diff_mean"]:+.4f} [{p["diff_lo"]:+.4f}, {p["diff_hi"]:+.4f}], '
                         f'wins {100 * p["wins"]:.0f} % of {p["episodes"]}')
        md.append(f'| {m} | ' + ' | '.join(cells) + ' |')
    return md + ['']


def _curves(records, settings, methods, csv_path, png_path, label) -> list[str]:
    """Eval MAE vs training step, mean +- std over seeds (paper Fig. 3)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    curves: dict[tuple, list] = {}
    for rec in records.values():
        j = rec['job']
        c = rec['result']['training']['curve']
        curves.setdefault((j['setting'], j['method']), []).append(c)
    rows = []
    fig, axes = plt.subplots(1, len(settings), figsize=(6 * len(settings), 4), squeeze=False)
    for ax, s in zip(axes[0], settings):
        for m in methods:
            runs = curves.get((s.name, m), [])
            if not runs:
                continue
            steps = runs[0]['step']
            y = np.array([r['eval_mae_mean'] for r in runs])
            mu, sd = y.mean(0), y.std(0)
            for k, st in enumerate(steps):
                rows.append({'preset': label, 'setting': s.name, 'method': m, 'step': st,
                             'runs': len(runs),
                             'eval_mae_mean': float(mu[k]), 'eval_mae_std': float(sd[k])})
            ax.plot(steps, mu, label=m)
            ax.fill_between(steps, mu - sd, mu + sd, alpha=0.2)
        ax.set_title(f'{s.name} ({label} preset): {s.n_drones} drone(s), {s.budget:g} m, '
                     f'alpha {s.alpha}',
                     fontsize=10)
        ax.set_xlabel('training step')
        ax.set_ylabel('eval MAE(x_a) (ppm), mean +- std over runs')
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    write_atomic(png_path, lambda f: fig.savefig(f, dpi=110, format='png'))
    plt.close(fig)
    sweep.write_csv(csv_path, rows)
    return ['The learning curves (mean +- std over runs of the greedy policy\'s evaluation '
            f'MAE): `{os.path.basename(csv_path)}`.', '']


def _bars(command, summary, settings: list[Setting], methods, png_path, label) -> None:
    """MAE(x_a)/MAE(x_b) per method and setting with 95 % CIs, one panel per plume set
    (budgets: against the budget)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    psets = list(dict.fromkeys(p for s in settings for p in s.plume_sets))
    fig, axes = plt.subplots(1, len(psets), figsize=(7 * len(psets), 4.5), squeeze=False)
    by = {(s['setting'], s['plumes'], s['method']): s for s in summary}
    for ax, pset in zip(axes[0], psets):
        cols = [s for s in settings if pset in s.plume_sets]
        width = 0.8 / len(methods)
        for k, m in enumerate(methods):
            pts = [(i, by[(c.name, pset, m)]) for i, c in enumerate(cols)
                   if (c.name, pset, m) in by]
            if not pts:
                continue
            x = np.array([i for i, _ in pts], float)
            mu = np.array([s['ratio_mean'] for _, s in pts])
            err = np.array([[s['ratio_mean'] - s['ratio_lo'] for _, s in pts],
                            [s['ratio_hi'] - s['ratio_mean'] for _, s in pts]])
            if command == 'budgets':
                ax.errorbar([cols[int(i)].budget for i in x], mu, yerr=err, marker='o',
                            capsize=3, label=m)
            else:
                ax.bar(x - 0.4 + (k + 0.5) * width, mu, width, yerr=err, capsize=2, label=m)
        if command == 'budgets':
            ax.set_xlabel('budget per drone (m)')
        else:
            ax.set_xticks(range(len(cols)), [c.name for c in cols], fontsize=8, rotation=10)
        ax.set_yscale('log')
        ax.set_ylabel('MAE(x_a) / MAE(x_b), mean [95 % CI]')
        ax.set_title(f'{command} ({label} preset): plumes {pset}', fontsize=10)
        ax.grid(True, axis='y', alpha=0.3)
        ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    write_atomic(png_path, lambda f: fig.savefig(f, dpi=110, format='png'))
    plt.close(fig)
