"""smog demo (`make demo`): the 3-drone mission over ROS 2, recorded, summarised and drawn.

    python -m smog_bringup.demo [--mode greedy_variance] [--episodes 1] [--seed 0] [--out out/demo]

Runs the mission launch file once through smog's launch runner (a subprocess; its prefixed
output is streamed here) while an in-process rclpy Recorder writes every mission topic to
OUT/mission.mcap. After the runner exits, everything else is computed from that recording
(and, it being a simulation, from the scenario's truth):
  OUT/summary.json     per episode: slots, final MAE(x_a) and MAE(x_b) vs the truth, distance
                       flown and rewards per drone, lost drones, scheme, bias, alpha, delta, seed
  OUT/maps.png         truth, background x_b, final analysis x_a with the drones' tracks,
                       posterior variance
  OUT/convergence.png  MAE(x_a) per slot and the team reward per slot
The scheme is read from the recorded rewards; bias, alpha and delta from the assimilator's
installed parameters file (the launch file does not override them).
The ROS graph is private: ROS_DOMAIN_ID is derived from the pid unless set, discovery is
localhost only; episode 0 waits until the recorder has discovered the global state.
Exit status 0 on success (a node that fails to shut down after a complete, recorded mission
is a warning), 1 when the mission or its recording fails, 2 on bad arguments, 130 when
interrupted (SIGINT, SIGTERM, SIGHUP: the mission is stopped and the partial recording closed).
"""
from __future__ import annotations

import argparse
import collections
import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from smog_planner.policies import POLICY_NAMES

PREFIX = 'smog demo:'


class DemoError(Exception):
    """The mission or its recording failed; the message says what and where to look."""


# ------------------------------------------------------------------------------ arguments

def parse_args(argv=None):
    p = argparse.ArgumentParser(
        prog='smog-demo', description='Run the multi-drone mission over ROS 2 once; write a '
        'summary, map pictures and an MCAP recording.')
    p.add_argument('--mode', default='greedy_variance', choices=POLICY_NAMES,
                   help='policy of every drone (default: greedy_variance; greedy is the '
                   'learned C51 policy and needs --checkpoint)')
    p.add_argument('--episodes', type=int, default=1, help='episodes to fly (default 1)')
    p.add_argument('--seed', type=int, default=0, help='mission seed (default 0)')
    p.add_argument('--out', default=os.path.join('out', 'demo'),
                   help='output folder (default out/demo)')
    p.add_argument('--drones', type=int, default=3, help='fleet size, 1-8 (default 3)')
    p.add_argument('--checkpoint', default='', help='C51 checkpoint for --mode greedy')
    p.add_argument('--time-scale', type=float, default=0.0,
                   help='simulated seconds per wall-clock second; 0 = as fast as possible '
                   '(default), 1 = real time')
    p.add_argument('--timeout', type=float, default=1800.0,
                   help='give up after this many seconds (default 1800); a mission that '
                   'closes no slot for 60 s + 150 s x time-scale is given up too')
    p.add_argument('--quiet', action='store_true', help="don't stream the nodes' output")
    a = p.parse_args(argv)
    if a.episodes < 1:
        p.error('--episodes must be >= 1')
    if not 1 <= a.drones <= 8:
        p.error('--drones must be 1..8 (the launch file has 8 drone groups)')
    if a.mode == 'greedy' and not a.checkpoint:
        p.error('--mode greedy (the learned policy) needs --checkpoint FILE')
    if a.time_scale < 0 or a.timeout <= 0:
        p.error('--time-scale must be >= 0 and --timeout > 0')
    return a


def private_ros_env(environ=os.environ) -> dict:
    """The demo's ROS settings: the user's ROS_DOMAIN_ID or one derived from the pid (5-101,
    clear of the default 0), and automatic discovery limited to this machine."""
    env = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    env['ROS_DOMAIN_ID'] = environ.get('ROS_DOMAIN_ID') or str(5 + os.getpid() % 97)
    return env


# ------------------------------------------------------------------------------ running

class Runner:
    """The launch runner as a subprocess in its own session; its output streamed and kept."""

    def __init__(self, arguments: dict, quiet: bool, stream=sys.stdout):
        cmd = [sys.executable, '-m', 'smog_bringup.launch_main']
        cmd += [f'{k}:={v}' for k, v in arguments.items()]
        self.cmd = cmd
        self.tail = collections.deque(maxlen=60)
        self.lines = 0
        self.quiet, self.stream = quiet, stream
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True, bufsize=1, start_new_session=True)
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self):
        for line in self.proc.stdout:
            self.lines += 1
            self.tail.append(line.rstrip('\n'))
            if not self.quiet:
                self.stream.write(line)
                self.stream.flush()

    def interrupt(self):
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)

    def kill(self):
        """SIGKILL the runner's session: the runner, or nodes it left behind."""
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass                    # all gone (the usual case once the runner has exited)
        if self.proc.poll() is None:
            self.proc.wait()

    def stop(self, grace: float = 30.0) -> int:
        """SIGINT (the runner stops its nodes), then SIGKILL after grace seconds."""
        self.interrupt()
        try:
            return self.finish(grace)
        except subprocess.TimeoutExpired:
            self.kill()
            return self.finish(None)

    def finish(self, timeout) -> int:
        rc = self.proc.wait(timeout=timeout)
        self.reader.join(timeout=5)
        return rc


class Progress:
    """What the recorder has seen of the slot protocol (to know when the recording is whole)."""

    def __init__(self):
        from smog_msgs.msg import GlobalState, RewardSplit
        self._types = {'/smog/global_state': GlobalState, '/smog/rewards': RewardSplit}
        self.lock = threading.Lock()
        self.done_steps: dict[int, int] = {}              # episode -> last step (done)
        self.rewards: dict[int, set] = collections.defaultdict(set)
        self.last_state = time.monotonic()                # when the last global state came

    def __call__(self, topic, data, _log_time):
        if topic not in self._types:
            return
        from rclpy.serialization import deserialize_message
        m = deserialize_message(data, self._types[topic])
        with self.lock:
            if topic == '/smog/rewards':
                self.rewards[m.episode].add(m.step)
                return
            self.last_state = time.monotonic()
            if m.done:
                self.done_steps[m.episode] = m.step

    def complete(self, episodes: int) -> bool:
        with self.lock:
            return all(e in self.done_steps and
                       self.rewards[e] >= set(range(1, self.done_steps[e] + 1))
                       for e in range(episodes))


def fly(args, recording_path: str, n_drones: int) -> dict:
    """Run the mission with a Recorder up; returns run facts; raises DemoError on failure."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    from .recorder import Recorder, mission_topics

    # Our own SIGINT handling (KeyboardInterrupt in this thread), not rclpy's: on Ctrl-C the
    # runner must be stopped and the recording closed, not the context shut under the spinner.
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    progress = Progress()
    recorder = Recorder(recording_path, mission_topics(n_drones),
                        node_name=f'smog_demo_recorder_{os.getpid()}', on_message=progress)
    executor = SingleThreadedExecutor()
    executor.add_node(recorder)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    runner, t0, interrupted = None, time.monotonic(), False
    try:
        # viewers=1: episode 0 waits until the recorder has discovered the global state.
        arguments = {'n_drones': n_drones, 'mode': args.mode, 'episodes': args.episodes,
                     'seed': args.seed, 'time_scale': args.time_scale, 'viewers': 1}
        if args.checkpoint:
            arguments['checkpoint'] = os.path.abspath(args.checkpoint)
        runner = Runner(arguments, args.quiet)
        # A slot takes at most one flight across the map and a hover: at time_scale 1 about
        # 140 s; no new global state for much longer means a node is gone (a dead policy
        # leaves its drone waiting, and the assimilator waits for it).
        stall_s = 60.0 + 150.0 * args.time_scale
        try:
            while runner.proc.poll() is None:
                now = time.monotonic()
                if now - t0 > args.timeout:
                    runner.stop()
                    raise DemoError(f'the mission did not finish within {args.timeout:.0f} s '
                                    '(--timeout); stopped it. Last output:\n' +
                                    '\n'.join(runner.tail))
                if now - progress.last_state > stall_s:
                    runner.stop()
                    raise DemoError(f'no slot was closed for {stall_s:.0f} s (a node died or '
                                    'hangs?); stopped the mission. Last output:\n' +
                                    '\n'.join(runner.tail))
                time.sleep(0.1)
            rc = runner.finish(None)
        except KeyboardInterrupt:
            interrupted = True
            rc = runner.stop()
        wall = time.monotonic() - t0
        # The recorder may still be draining its queues when the nodes are gone.
        deadline = time.monotonic() + 10.0
        while not interrupted and not progress.complete(args.episodes) \
                and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.2)
    finally:
        if runner is not None:
            runner.kill()
        executor.shutdown()
        spinner.join(timeout=10)
        recorder.close()
        counts = dict(recorder.recording.counts)
        recorder.destroy_node()
        rclpy.try_shutdown()
    if interrupted:
        raise KeyboardInterrupt
    if not progress.complete(args.episodes):
        missing = [e for e in range(args.episodes) if e not in progress.done_steps]
        silent = [t for t, _, _ in mission_topics(n_drones) if not counts.get(t)]
        why = (f'the launch runner exited with status {rc}' if rc != 0 else
               f'the runner exited cleanly but the recording lacks the end of episode(s) '
               f'{missing or "?"} (final global state or rewards)')
        raise DemoError(f'the mission failed: {why}' +
                        (f'; nothing was recorded on {silent}' if silent else '') +
                        f'. Recording: {recording_path}. Last output:\n' +
                        '\n'.join(runner.tail))
    # Every episode was flown and recorded; a non-zero status now is a node that did not
    # shut down cleanly: said, and kept in the summary, but the mission's results stand.
    problems = [line for line in runner.tail if '[ERROR]' in line] if rc != 0 else []
    return {'runner_exit_status': rc, 'wall_s': wall, 'message_counts': counts,
            'runner_command': ' '.join(runner.cmd), 'shutdown_problems': problems}


# ------------------------------------------------------------------------------ analysis

@dataclass
class Episode:
    """One episode as recorded: keyed messages, first copy kept."""

    episode: int
    start: object = None
    states: dict = field(default_factory=dict)        # step -> GlobalState
    rewards: dict = field(default_factory=dict)       # step -> RewardSplit
    observations: dict = field(default_factory=lambda: collections.defaultdict(dict))
    waypoints: dict = field(default_factory=lambda: collections.defaultdict(dict))


def load_recording(path: str) -> tuple[dict, object]:
    """Episodes (by number) and the background map message from a mission recording."""
    from .recorder import read_messages
    episodes: dict[int, Episode] = {}
    background = None

    def ep(e):
        return episodes.setdefault(e, Episode(e))

    for topic, m, _, _ in read_messages(path):
        if topic == '/smog/global_state':
            ep(m.episode).states.setdefault(m.step, m)
        elif topic == '/smog/rewards':
            ep(m.episode).rewards.setdefault(m.step, m)
        elif topic == '/smog/episode_start':
            e = ep(m.episode)
            e.start = e.start or m
        elif topic == '/smog/background':
            background = background or m
        elif topic.endswith('/observation'):
            ep(m.episode).observations[m.drone_id].setdefault(m.step, m)
        elif topic.endswith('/waypoint'):
            ep(m.episode).waypoints[m.drone_id].setdefault(m.step, m)
    return episodes, background


def check_complete(episodes: dict, expected: int):
    """Raise DemoError unless every episode has every slot's state (in order) and reward."""
    for e in range(expected):
        if e not in episodes:
            raise DemoError(f'the recording has no messages of episode {e}')
        ep = episodes[e]
        steps = sorted(ep.states)
        last = steps[-1] if steps else -1
        if steps != list(range(last + 1)) or last < 0 or not ep.states[last].done:
            missing = sorted(set(range(last + 1)) - set(steps))
            raise DemoError(f'episode {e}: the recording misses global states {missing} or the '
                            f'final (done) state (has steps {steps[:3]}..{steps[-3:]})')
        missing = sorted(set(range(1, last + 1)) - set(ep.rewards))
        if missing:
            raise DemoError(f'episode {e}: the recording misses the rewards of slots {missing}')
        if ep.start is None:
            raise DemoError(f'episode {e}: the recording misses its EpisodeStart')
        # A drone active after slot t reported slot t (the assimilator waited for it), and
        # a drone active after slot t - 1 was sent a waypoint for slot t.
        for i, d in enumerate(ep.states[0].drone_ids):
            no_obs = [t for t in steps if ep.states[t].active[i] and t not in ep.observations[d]]
            no_wp = [t for t in steps[1:] if ep.states[t - 1].active[i]
                     and t not in ep.waypoints[d]]
            if no_obs or no_wp:
                what = ([f'observations of slots {no_obs}'] if no_obs else []) + \
                    ([f'waypoints of slots {no_wp}'] if no_wp else [])
                raise DemoError(f"episode {e}: the recording misses {d}'s "
                                f"{' and '.join(what)}")


def mission_parameters() -> dict:
    """The assimilator's configured background model and scheme (the launch file sets only
    n_drones, episodes and seed), from its installed parameters file."""
    import yaml
    from ament_index_python.packages import get_package_share_directory
    path = os.path.join(get_package_share_directory('smog_bringup'), 'config',
                        'assimilator.yaml')
    with open(path) as f:
        p = yaml.safe_load(f)['assimilator']['ros__parameters']
    return {k: p[k] for k in ('scheme', 'bias', 'alpha', 'delta', 'K', 'v0', 'budgets',
                              'scenario')}


def _path_length(xy: np.ndarray) -> float:
    return float(np.hypot(*np.diff(xy, axis=0).T).sum()) if len(xy) > 1 else 0.0


def summarize_episode(ep: Episode, truth: np.ndarray, x_b: np.ndarray, params: dict,
                      seed: int) -> dict:
    from smog_common.convert import map_values
    steps = sorted(ep.states)
    final = ep.states[steps[-1]]
    ids = list(final.drone_ids)
    mae = [float(np.mean(np.abs(map_values(ep.states[t].analysis) - truth))) for t in steps]
    team = [float(ep.rewards[t].team_reward) for t in steps[1:]]
    rewards = {d: 0.0 for d in ids}
    for t in steps[1:]:
        r = ep.rewards[t]
        for d, v in zip(r.drone_ids, r.rewards):
            rewards[d] = rewards.get(d, 0.0) + float(v)
    start_budget = dict(zip(ep.start.drone_ids, ep.start.budgets))
    distance, used, cells, moves, lost = {}, {}, {}, {}, []
    for i, d in enumerate(ids):
        obs = [ep.observations[d][t] for t in sorted(ep.observations[d])]
        xy = np.array([[o.position.x, o.position.y] for o in obs]).reshape(-1, 2)
        distance[d] = _path_length(xy)
        used[d] = float(start_budget[d] - obs[-1].budget_remaining) if obs else 0.0
        cells[d] = [int(o.cell) for o in obs]
        moves[d] = max(sum(1 for o in obs if not o.landed) - 1, 0)
        if not final.active[i] and not (obs and obs[-1].landed):
            lost.append(d)
    scheme = ep.rewards[steps[1]].scheme if len(steps) > 1 else params['scheme']
    gt = scheme.startswith('gt_')
    mae_b = float(np.mean(np.abs(x_b - truth)))
    return {
        'episode': ep.episode, 'steps': steps[-1], 'seed': seed,
        'scheme': scheme, 'bias': params['bias'], 'alpha': params['alpha'],
        'delta_per_m': params['delta'],
        'mae_analysis_ppm': mae[-1], 'mae_background_ppm': mae_b,
        'mae_reduction': 1.0 - mae[-1] / mae_b if mae_b > 0 else None,
        'mean_variance_ppm2': float(np.mean(map_values(final.variance))),
        'distance_flown_m': distance, 'budget_used_m': used,
        'rewards': rewards, 'team_reward_sum': float(np.sum(team)),
        'reward_unit': '1 (dimensionless)' if gt else 'ppm',
        'lost': lost, 'start_cells': [int(c) for c in ep.start.start_cells],
        'moves': moves, 'cells_sensed': cells,
        'mae_analysis_per_step_ppm': mae, 'team_reward_per_step': team,
    }


# ------------------------------------------------------------------------------ pictures

TRACK_COLOURS = ('#ff3b30', '#00e5ff', '#ffffff', '#ff9500', '#ff2dd1', '#7dff3b', '#3b7dff',
                 '#ffe600')


def _image(ax, grid, values, title, label, cmap, norm, fig):
    im = ax.imshow(np.asarray(values).reshape(grid.shape), origin='lower', extent=grid.extent,
                   cmap=cmap, norm=norm, interpolation='nearest')
    ax.set_title(title, fontsize=10)
    ax.set_xlabel('x east (m)')
    ax.set_ylabel('y north (m)')
    cb = fig.colorbar(im, ax=ax, fraction=0.046, pad=0.03)
    cb.set_label(label)
    return im


def _tracks(ax, grid, summary, ids, legend: bool):
    from matplotlib import patheffects
    outline = [patheffects.withStroke(linewidth=3.2, foreground='black')]
    n = len(ids)
    for i, d in enumerate(ids):
        cells = summary['cells_sensed'][d]
        if not cells:
            continue
        # A small per-drone offset keeps shared cells and segments apart.
        off = (i - (n - 1) / 2) * 0.09 * grid.resolution
        xy = grid.centre(np.array(cells)) + off
        c = TRACK_COLOURS[i % len(TRACK_COLOURS)]
        label = f"{d}: {summary['distance_flown_m'][d]:.0f} m, {summary['moves'][d]} moves"
        if d in summary['lost']:
            label += ' (lost)'
        ax.plot(xy[:, 0], xy[:, 1], '-', color=c, lw=1.6, path_effects=outline, label=label,
                zorder=3)
        ax.plot(*xy[0], 'o', ms=9, mfc=c, mec='black', mew=1.2, zorder=4)
        ax.plot(*xy[-1], 'X' if d in summary['lost'] else 's', ms=9, mfc=c, mec='black',
                mew=1.2, zorder=4)
    if legend:
        from matplotlib.lines import Line2D
        handles, labels = ax.get_legend_handles_labels()
        handles += [Line2D([], [], ls='', marker='o', mfc='grey', mec='black', ms=8),
                    Line2D([], [], ls='', marker='s', mfc='grey', mec='black', ms=8)]
        labels += ['start cell', 'last cell']
        return handles, labels
    return None


def plot_maps(path, grid, truth, x_b, final_state, summary, mission: dict):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from matplotlib.colors import PowerNorm, SymLogNorm

    from smog_common.convert import map_values
    x_a = map_values(final_state.analysis)
    var = map_values(final_state.variance)
    ids = list(final_state.drone_ids)
    vmax = float(max(truth.max(), x_b.max(), x_a.max()))
    conc = PowerNorm(gamma=0.5, vmin=0.0, vmax=vmax)
    fig, axes = plt.subplots(2, 2, figsize=(12, 10.6), constrained_layout=True)
    (a, b), (c, d) = axes
    label = 'propylene (ppm, square-root scale)'
    _image(a, grid, truth, f"Truth $x_t$ ({mission['scenario']})\nmean {truth.mean():.1f} ppm, "
           f"max {truth.max():.0f} ppm", label, 'viridis', conc, fig)
    _image(b, grid, x_b, f"Background $x_b$ (/smog/background)\nMAE vs truth "
           f"{summary['mae_background_ppm']:.3g} ppm; bias {summary['bias']}, "
           f"alpha {summary['alpha']}", label, 'viridis', conc, fig)
    _image(c, grid, x_a, f"Analysis $x_a$ after slot {summary['steps']}, with the drones' "
           f"tracks\n"
           f"MAE vs truth {summary['mae_analysis_ppm']:.3g} ppm "
           f"({100 * (summary['mae_reduction'] or 0):.0f}% below $x_b$)", label, 'viridis',
           conc, fig)
    handles, labels = _tracks(c, grid, summary, ids, legend=True)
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


def plot_convergence(path, summaries, mission: dict):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(9, 7.4), sharex=True,
                                      constrained_layout=True)
    many = len(summaries) > 1
    for k, s in enumerate(summaries):
        colour = f'C{k}'
        mae = s['mae_analysis_per_step_ppm']
        tag = f"episode {s['episode']}" if many else 'analysis'
        top.plot(range(len(mae)), mae, 'o-', color=colour, ms=4, label=f'MAE($x_a$), {tag}')
        if k == 0 or s['mae_background_ppm'] != summaries[0]['mae_background_ppm']:
            top.axhline(s['mae_background_ppm'], color='black' if k == 0 else colour, ls='--',
                        lw=1, label=f"MAE($x_b$) = {s['mae_background_ppm']:.3g} ppm, "
                        'background' + (f", episode {s['episode']}" if k else ''))
        top.annotate(f'{mae[-1]:.3g} ppm', (len(mae) - 1, mae[-1]), textcoords='offset points',
                     xytext=(0, 8), ha='center', fontsize=9, color=colour)
        steps = np.arange(1, len(s['team_reward_per_step']) + 1)
        if many:
            bottom.plot(steps, s['team_reward_per_step'], 'o-', color=colour, ms=4, label=tag)
        else:
            bottom.bar(steps, s['team_reward_per_step'], color=colour, width=0.7,
                       label='team reward $R_t$')
    top.set_ylabel('MAE vs truth (ppm)')
    top.set_ylim(bottom=0)
    top.set_title('Mean absolute error of the analysis per slot (slot 0: start-cell sensing)',
                  fontsize=10)
    top.legend(fontsize=9)
    top.grid(alpha=0.3)
    s0 = summaries[0]
    bottom.axhline(0, color='black', lw=0.8)
    bottom.set_ylabel(f"team reward $R_t$ ({s0['reward_unit']})")
    bottom.set_xlabel('slot t')
    bottom.set_title(f"Team reward per slot (scheme {s0['scheme']}: "
                     r"$R_t = \mathrm{mean}(x_{a,t-1} - x_{a,t})$)"
                     if not s0['scheme'].startswith('gt_') else
                     f"Team reward per slot (scheme {s0['scheme']}, uses the truth)",
                     fontsize=10)
    bottom.legend(fontsize=9)
    bottom.grid(alpha=0.3)
    bottom.xaxis.get_major_locator().set_params(integer=True)
    fig.suptitle(f"smog mission: {mission['n_drones']} drones, policy {mission['mode']}, "
                 f"seed {mission['seed']}, bias {s0['bias']}, alpha {s0['alpha']}, delta "
                 f"{s0['delta_per_m']} /m", fontsize=11)
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ------------------------------------------------------------------------------ main

def _result_line(summaries) -> str:
    parts = []
    for s in summaries:
        flown = '/'.join(f'{v:.0f}' for v in s['distance_flown_m'].values())
        parts.append(f"episode {s['episode']}: {s['steps']} slots, MAE(x_a) "
                     f"{s['mae_analysis_ppm']:.3g} ppm vs MAE(x_b) "
                     f"{s['mae_background_ppm']:.3g} ppm "
                     f"({-100 * (s['mae_reduction'] or 0):+.0f}%), flown {flown} m, "
                     f"lost {', '.join(s['lost']) or 'none'}")
    s0 = summaries[0]
    return (f"result: {'; '.join(parts)} [scheme {s0['scheme']}, bias {s0['bias']}, alpha "
            f"{s0['alpha']}, delta {s0['delta_per_m']} /m, seed {s0['seed']}]")


def run(args) -> int:
    os.environ.update(private_ros_env())
    os.environ.pop('ROS_STATIC_PEERS', None)   # localhost only, whatever the shell says
    os.environ.setdefault('PYTHONUNBUFFERED', '1')
    out = os.path.abspath(args.out)
    os.makedirs(out, exist_ok=True)
    files = {k: os.path.join(out, v) for k, v in
             [('recording', 'mission.mcap'), ('summary', 'summary.json'),
              ('maps', 'maps.png'), ('convergence', 'convergence.png')]}
    for f in files.values():         # nothing stale from an earlier run can pass for this one
        if os.path.exists(f):
            os.remove(f)
    print(f"{PREFIX} {args.drones} drones, policy {args.mode}, {args.episodes} episode(s), "
          f"seed {args.seed}; ROS_DOMAIN_ID {os.environ['ROS_DOMAIN_ID']}, discovery "
          f"localhost only; recording to {files['recording']}", flush=True)

    run_facts = fly(args, files['recording'], args.drones)

    from smog_common.convert import map_grid, map_values
    from smog_drone_sim.plume import scenario_from
    params = mission_parameters()
    scenario = scenario_from(params['scenario'] or '')
    episodes, background = load_recording(files['recording'])
    try:
        check_complete(episodes, args.episodes)
    except DemoError as exc:
        raise DemoError(f'{exc}: the recorder missed messages the nodes exchanged (see '
                        f"{files['recording']})") from None
    if background is None:
        raise DemoError('the recording has no background map (/smog/background)')
    grid = map_grid(background)
    if (grid.width, grid.height) != (scenario.grid.width, scenario.grid.height):
        raise DemoError(f'the mission map is {grid.width} x {grid.height} but the scenario '
                        f'{scenario.name} is {scenario.grid.width} x {scenario.grid.height}')
    truth, x_b = scenario.truth, map_values(background)
    summaries = [summarize_episode(episodes[e], truth, x_b, params, args.seed)
                 for e in range(args.episodes)]
    mission = {'mode': args.mode, 'n_drones': args.drones, 'episodes': args.episodes,
               'seed': args.seed, 'time_scale': args.time_scale,
               'scheme': summaries[0]['scheme'], 'bias': params['bias'],
               'alpha': params['alpha'], 'delta_per_m': params['delta'], 'K': params['K'],
               'v0_ppm2': params['v0'], 'budget_m': params['budgets'],
               'scenario': scenario.name, 'grid': {'width': grid.width, 'height': grid.height,
                                                   'resolution_m': grid.resolution},
               'ros_domain_id': int(os.environ['ROS_DOMAIN_ID']),
               'runner_exit_status': run_facts['runner_exit_status'],
               'shutdown_problems': run_facts['shutdown_problems'],
               'wall_s': round(run_facts['wall_s'], 2),
               'recorded_messages': dict(sorted(run_facts['message_counts'].items()))}
    with open(files['summary'], 'w') as f:
        json.dump({'mission': mission, 'episodes': summaries,
                   'files': {k: os.path.basename(v) for k, v in files.items()}}, f, indent=1)
    last = summaries[-1]
    plot_maps(files['maps'], grid, truth, x_b, episodes[last['episode']].states[last['steps']],
              last, mission)
    plot_convergence(files['convergence'], summaries, mission)

    n_msgs = sum(run_facts['message_counts'].values())
    n_topics = sum(1 for v in run_facts['message_counts'].values() if v)
    print(f"{PREFIX} mission done in {run_facts['wall_s']:.1f} s; recorded {n_msgs} messages on "
          f"{n_topics} topics")
    print(f"  recording    {files['recording']}  (MCAP, ros2msg/cdr: Foxglove, ros2 bag info)")
    print(f"  summary      {files['summary']}")
    print(f"  maps         {files['maps']}")
    print(f"  convergence  {files['convergence']}")
    if run_facts['runner_exit_status'] != 0:
        print(f"{PREFIX} warning: the mission finished and was recorded, but the launch runner "
              f"exited with status {run_facts['runner_exit_status']} while shutting the nodes "
              'down:\n  ' + '\n  '.join(run_facts['shutdown_problems'] or ['(no error lines)']),
              file=sys.stderr, flush=True)
    print(_result_line(summaries), flush=True)
    return 0


def _terminate(signum, frame):
    raise KeyboardInterrupt    # SIGTERM/SIGHUP: stop the mission and close the recording too


def main(argv=None) -> int:
    args = parse_args(argv)
    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, _terminate)
    try:
        return run(args)
    except DemoError as exc:
        print(f'{PREFIX} error: {exc}', file=sys.stderr, flush=True)
        return 1
    except KeyboardInterrupt:
        print(f'{PREFIX} interrupted; the partial recording is in {args.out}', file=sys.stderr)
        return 130


if __name__ == '__main__':
    sys.exit(main())
