"""The demo's pictures from a mission recording and its summary (report.py): maps.png (truth,
background, final analysis with the drones' tracks and flown paths, posterior variance) and
convergence.png (MAE and team reward per slot; gaps where the recording lacks a slot).
Matplotlib, Agg: no display needed."""
from __future__ import annotations

import numpy as np

from smog_common.convert import map_values

from .report import Recording

TRACK_COLOURS = ('#ff3b30', '#00e5ff', '#ffffff', '#ff9500', '#ff2dd1', '#7dff3b', '#3b7dff',
                 '#ffe600')


def draw(maps_path, convergence_path, recording: Recording, truth: np.ndarray, summary: dict):
    """maps.png (the last episode's last recorded maps and tracks) and convergence.png; the
    summary has at least one episode."""
    summaries, mission = summary['episodes'], summary['mission']
    last = summaries[-1]
    ep = recording.episodes[last['episode']]
    plot_maps(maps_path, recording.grid, truth, recording.background,
              ep.states[last['steps']], last, mission, ep.paths)
    plot_convergence(convergence_path, summaries, mission)


def _values(series) -> np.ndarray:
    """A summary's per-slot series as floats, NaN (a gap) where the recording lacks the slot."""
    return np.array([np.nan if v is None else v for v in series], dtype=np.float64)


def _image(ax, grid, values, title, label, cmap, norm, fig):
    im = ax.imshow(np.asarray(values).reshape(grid.shape), origin='lower', extent=grid.extent,
                   cmap=cmap, norm=norm, interpolation='nearest')
    ax.set_title(title, fontsize=10)
    ax.set_xlabel('x east (m)')
    ax.set_ylabel('y north (m)')
    cb = fig.colorbar(im, ax=ax, fraction=0.046, pad=0.03)
    cb.set_label(label)
    return im


def _tracks(ax, grid, summary, ids, paths):
    """Each drone's sensed cells as a track, over the path it really flew (its status
    positions); the legend's handles and labels."""
    from matplotlib import colormaps, patheffects
    from matplotlib.lines import Line2D
    outline = [patheffects.withStroke(linewidth=3.2, foreground='black')]
    n = len(ids)
    for i, d in enumerate(ids):
        cells = summary['cells_sensed'][d]
        if not cells:
            continue
        # A small per-drone offset keeps shared cells and segments apart (within a cell).
        off = (i - (n - 1) / 2) * min(0.09, 0.6 / max(n - 1, 1)) * grid.resolution
        xy = grid.centre(np.array(cells)) + off
        # Past the bright palette (a large fleet), hues around the wheel.
        c = TRACK_COLOURS[i] if n <= len(TRACK_COLOURS) else colormaps['hsv'](i / n)
        flown = np.array(paths.get(d, ())).reshape(-1, 2)
        if len(flown) > 1:
            ax.plot(flown[:, 0], flown[:, 1], ':', color=c, lw=1.2, zorder=3)
        label = f"{d}: {summary['distance_flown_m'][d]:.0f} m, {summary['moves'][d]} moves"
        if d in summary['lost']:
            label += ' (lost)'
        ax.plot(xy[:, 0], xy[:, 1], '-', color=c, lw=1.6, path_effects=outline, label=label,
                zorder=3)
        ax.plot(*xy[0], 'o', ms=9, mfc=c, mec='black', mew=1.2, zorder=4)
        ax.plot(*xy[-1], 'X' if d in summary['lost'] else 's', ms=9, mfc=c, mec='black',
                mew=1.2, zorder=4)
    handles, labels = ax.get_legend_handles_labels()
    handles += [Line2D([], [], ls='', marker='o', mfc='grey', mec='black', ms=8),
                Line2D([], [], ls='', marker='s', mfc='grey', mec='black', ms=8)]
    labels = labels + ['start cell', 'last cell']
    if any(len(paths.get(d, ())) > 1 for d in ids):
        handles.append(Line2D([], [], ls=':', color='grey', lw=1.2))
        labels.append('flown (reported positions)')
    return handles, labels


def _pyplot():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def plot_maps(path, grid, truth, x_b, final_state, summary, mission: dict, paths=None):
    from matplotlib.colors import PowerNorm, SymLogNorm
    plt = _pyplot()
    x_a = map_values(final_state.analysis)
    var = map_values(final_state.variance)
    ids = list(final_state.drone_ids)
    vmax = float(max(truth.max(), x_a.max(), truth.max() if x_b is None else x_b.max()))
    conc = PowerNorm(gamma=0.5, vmin=0.0, vmax=vmax)
    fig, axes = plt.subplots(2, 2, figsize=(12, 10.6), constrained_layout=True)
    (a, b), (c, d) = axes
    label = 'propylene (ppm, square-root scale)'
    _image(a, grid, truth, f"Truth $x_t$ ({mission['scenario']})\nmean {truth.mean():.1f} ppm, "
           f"max {truth.max():.0f} ppm", label, 'viridis', conc, fig)
    if x_b is None:
        b.set_axis_off()
        b.set_title('Background $x_b$ (/smog/background): not in the recording', fontsize=10)
    else:
        _image(b, grid, x_b, f"Background $x_b$ (/smog/background)\nMAE vs truth "
               f"{summary['mae_background_ppm']:.3g} ppm; bias {summary['bias']}, "
               f"alpha {summary['alpha']}", label, 'viridis', conc, fig)
    below = ('' if summary['mae_reduction'] is None else
             f" ({100 * summary['mae_reduction']:.0f}% below $x_b$)")
    _image(c, grid, x_a, f"Analysis $x_a$ after slot {summary['steps']}, with the drones' "
           f"tracks\nMAE vs truth {summary['mae_analysis_ppm']:.3g} ppm{below}", label,
           'viridis', conc, fig)
    handles, labels = _tracks(c, grid, summary, ids, paths or {})
    _image(d, grid, var, f"Posterior variance diag($B - KHB$) after slot {summary['steps']}\n"
           f"mean {summary['mean_variance_ppm2']:.3g} ppm², max {var.max():.3g} ppm²",
           'posterior error variance (ppm², log scale; sensed cells ~0)', 'magma',
           SymLogNorm(linthresh=0.01, vmin=0.0, vmax=max(float(var.max()), 0.1)), fig)
    c.set_xlim(grid.extent[0], grid.extent[1])
    c.set_ylim(grid.extent[2], grid.extent[3])
    fig.legend(handles, labels, loc='outside lower center', ncol=min(len(labels), 5),
               fontsize=9, frameon=False)
    fig.suptitle(f"smog mission over ROS 2: {len(ids)} drones, policy {mission['mode']}, "
                 f"episode {summary['episode']} of {mission['episodes']}, seed "
                 f"{summary['seed']}\nscheme {summary['scheme']}, background bias "
                 f"{summary['bias']}, alpha {summary['alpha']}, delta "
                 f"{summary['delta_per_m']} /m, {grid.width} x {grid.height} cells of "
                 f"{grid.resolution:.0f} m", fontsize=11)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _mae_panel(ax, summaries, many: bool):
    for k, s in enumerate(summaries):
        colour, mae = f'C{k}', _values(s['mae_analysis_per_step_ppm'])
        tag = f"episode {s['episode']}" if many else 'analysis'
        ax.plot(range(len(mae)), mae, 'o-', color=colour, ms=4, label=f'MAE($x_a$), {tag}')
        if s['mae_background_ppm'] is not None and (
                k == 0 or s['mae_background_ppm'] != summaries[0]['mae_background_ppm']):
            ax.axhline(s['mae_background_ppm'], color='black' if k == 0 else colour, ls='--',
                       lw=1, label=f"MAE($x_b$) = {s['mae_background_ppm']:.3g} ppm, "
                       'background' + (f", episode {s['episode']}" if k else ''))
        ax.annotate(f'{mae[-1]:.3g} ppm', (len(mae) - 1, mae[-1]), textcoords='offset points',
                    xytext=(0, 8), ha='center', fontsize=9, color=colour)
    ax.set_ylabel('MAE vs truth (ppm)')
    ax.set_ylim(bottom=0)
    ax.set_title('Mean absolute error of the analysis per slot (slot 0: start-cell sensing)',
                 fontsize=10)
    ax.legend(fontsize=9)
    ax.grid(alpha=0.3)


def _reward_panel(ax, summaries, many: bool):
    for k, s in enumerate(summaries):
        team = _values(s['team_reward_per_step'])
        steps = np.arange(1, len(team) + 1)
        if many:
            ax.plot(steps, team, 'o-', color=f'C{k}', ms=4, label=f"episode {s['episode']}")
        else:
            ax.bar(steps, np.nan_to_num(team), color=f'C{k}', width=0.7,
                   label='team reward $R_t$')
    s0 = summaries[0]
    ax.axhline(0, color='black', lw=0.8)
    ax.set_ylabel(f"team reward $R_t$ ({s0['reward_unit']})")
    ax.set_xlabel('slot t')
    ax.set_title(f"Team reward per slot (scheme {s0['scheme']}: "
                 r"$R_t = \mathrm{mean}(x_{a,t-1} - x_{a,t})$)"
                 if not s0['scheme'].startswith('gt_') else
                 f"Team reward per slot (scheme {s0['scheme']}, uses the truth)", fontsize=10)
    ax.legend(fontsize=9)
    ax.grid(alpha=0.3)
    ax.xaxis.get_major_locator().set_params(integer=True)


def plot_convergence(path, summaries, mission: dict):
    plt = _pyplot()
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(9, 7.4), sharex=True,
                                      constrained_layout=True)
    many = len(summaries) > 1
    _mae_panel(top, summaries, many)
    _reward_panel(bottom, summaries, many)
    s0 = summaries[0]
    fig.suptitle(f"smog mission: {mission['n_drones']} drones, policy {mission['mode']}, "
                 f"seed {mission['seed']}, bias {s0['bias']}, alpha {s0['alpha']}, delta "
                 f"{s0['delta_per_m']} /m", fontsize=11)
    fig.savefig(path, dpi=110)
    plt.close(fig)
