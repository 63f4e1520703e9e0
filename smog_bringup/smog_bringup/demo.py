"""smog demo (`make demo`): the 3-drone mission over ROS 2, recorded, summarised and drawn.

    python -m smog_bringup.demo [--mode greedy_variance] [--episodes 1] [--seed 0] [--out out/demo]

Runs the mission launch file once through the mission runner (runner.py: smog's launch
runner as a subprocess; its prefixed output is streamed here) while an in-process rclpy
Recorder writes every mission topic to OUT/mission.mcap. After the runner exits, report.py
computes everything else from that recording (and, it being a simulation, from the
scenario's truth):
  OUT/summary.json     per episode: slots, final MAE(x_a) and MAE(x_b) vs the truth, distance
                       flown and rewards per drone, lost drones, scheme, bias, alpha, delta, seed
  OUT/maps.png         truth, background x_b, final analysis x_a with the drones' tracks,
                       posterior variance
  OUT/convergence.png  MAE(x_a) per slot and the team reward per slot
The scheme is read from the recorded rewards; bias, alpha, delta, K, v0, the budgets and the
scenario are the assimilator's parameters as the launch file resolves them: its config file
(assimilator.yaml), then the launch file's own values, which set alpha and delta (launch
arguments the demo leaves at their defaults).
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
import sys
import tempfile
import threading
import time

import yaml

from smog_common import topics
from smog_planner.policies import POLICY_NAMES

from . import launch_main, launcher, plots, report
from .runner import MissionRunner, RunnerTimeout, isolate_ros_graph

PREFIX = 'smog demo:'


class DemoError(Exception):
    """The mission or its recording failed; the message says what and where to look."""


# ------------------------------------------------------------------------------ arguments

def parse_args(argv=None):
    p = argparse.ArgumentParser(
        prog='smog-demo', description='Run the multi-drone mission over ROS 2 once; write a '
        'summary, map pictures and an MCAP recording.')
    p.add_argument('--mode', default='greedy_variance_per_m', choices=POLICY_NAMES,
                   help='policy of every drone (default: greedy_variance_per_m, the best on '
                   'the default mission; greedy is the '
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
    p.add_argument('--vehicle', default='sim', choices=('sim', 'sitl'),
                   help='sim: simulated drones (default); sitl: one ArduPilot Copter SITL '
                   'instance per drone, flown by mavlink_bridge (docs/ardupilot.md)')
    p.add_argument('--sitl-binary', default='', help='--vehicle sitl: the arducopter binary '
                   '(default: $SMOG_SITL_BINARY, else arducopter on PATH)')
    p.add_argument('--sitl-instance-base', type=int, default=0,
                   help='--vehicle sitl: drone i is SITL instance base + i (default 0)')
    p.add_argument('--budget', type=float, default=None,
                   help='flight budget per drone, m (default: the launch file\'s, 2000)')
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
    if a.budget is not None and not a.budget > 0:
        p.error('--budget must be > 0')
    if a.vehicle == 'sitl' and a.time_scale:
        p.error('--time-scale is the simulated drones\'; SITL runs at its own speedup (10)')
    return a


def launch_arguments(args) -> dict:
    # viewers=1: episode 0 waits until the recorder has discovered the global state.
    arguments = {'n_drones': args.drones, 'mode': args.mode, 'episodes': args.episodes,
                 'seed': args.seed, 'time_scale': args.time_scale, 'viewers': 1}
    if args.checkpoint:
        arguments['checkpoint'] = os.path.abspath(args.checkpoint)
    if args.budget is not None:
        arguments['budget'] = args.budget
    if args.vehicle == 'sitl':
        arguments.update(vehicle='sitl', sitl_instance_base=args.sitl_instance_base,
                         sitl_binary=os.path.abspath(args.sitl_binary) if args.sitl_binary
                         else '')
    return arguments


def assimilator_parameters(arguments: dict) -> dict:
    """The assimilator's parameters as the mission launch file gives them with ``arguments``:
    its params files in command-line order (later ones win, as in rcl), entries for
    '/**' and for the node itself."""
    description = launcher.LaunchDescription(launch_main.launch_file([]))
    with tempfile.TemporaryDirectory() as params_dir:
        specs = description.resolve(arguments, params_dir=params_dir)
        spec = next(s for s in specs if s.node_name == '/assimilator')
        params = {}
        for flag, path in zip(spec.cmd, spec.cmd[1:]):
            if flag != '--params-file':
                continue
            with open(path) as f:
                for node, entry in (yaml.safe_load(f) or {}).items():
                    if node == '/**' or '/' + node.lstrip('/') == spec.node_name:
                        params.update(entry.get('ros__parameters', {}))
    return params


# ------------------------------------------------------------------------------ flying

class Progress:
    """What the recorder has seen of the slot protocol (to know when the recording is whole)."""

    def __init__(self):
        from smog_msgs.msg import GlobalState, RewardSplit
        self._types = {topics.GLOBAL_STATE: GlobalState, topics.REWARDS: RewardSplit}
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
            if topic == topics.REWARDS:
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


class MissionRecorder:
    """The mission topics recorded by an rclpy Recorder node, spun on a thread of its own."""

    def __init__(self, path: str, n_drones: int):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        from .recorder import Recorder, mission_topics
        # Our own SIGINT handling (KeyboardInterrupt in the main thread), not rclpy's: on
        # Ctrl-C the runner must be stopped and the recording closed, not the context shut
        # under the spinner.
        rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
        every = mission_topics(n_drones)
        self.topics = [t for t, _, _ in every]
        self.progress = Progress()
        # The global state last (see recorder.after_publishers).
        (self.gate,) = [t for t in every if t[0] == topics.GLOBAL_STATE]
        self.node = Recorder(path, [t for t in every if t is not self.gate],
                             node_name=f'smog_demo_recorder_{os.getpid()}',
                             on_message=self.progress)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.spinner = threading.Thread(target=self.executor.spin, daemon=True)
        self.spinner.start()

    def open_gate(self, timeout_s: float = 60.0):
        """Subscribe the global state once every other topic has a publisher (or after
        timeout_s, with a warning), on a thread, while the mission starts."""
        from .recorder import after_publishers

        def warn(missing):
            print(f'{PREFIX} warning: recording without publishers on {missing}',
                  file=sys.stderr, flush=True)
        after_publishers(self.node, [t for t in self.topics if t != self.gate[0]],
                         lambda: self.node.record(*self.gate), timeout_s=timeout_s,
                         on_timeout=warn)

    def drain(self, episodes: int, timeout: float = 10.0):
        # The recorder may still be draining its queues when the nodes are gone.
        deadline = time.monotonic() + timeout
        while not self.progress.complete(episodes) and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.2)

    def close(self) -> dict:
        """Finish the file and the node; the message count per topic."""
        import rclpy
        self.executor.shutdown()
        self.spinner.join(timeout=10)
        self.node.close()
        counts = dict(self.node.recording.counts)
        self.node.destroy_node()
        rclpy.try_shutdown()
        return counts


def supervise(runner: MissionRunner, args, progress: Progress) -> int:
    """The runner's exit status; DemoError when it overstays (stopped), KeyboardInterrupt
    after stopping it."""
    # A slot takes at most one flight across the map and a hover: at time_scale 1 about
    # 140 s; no new global state for much longer means a node is gone (a dead policy
    # leaves its drone waiting, and the assimilator waits for it).
    stall_s = 60.0 + 150.0 * args.time_scale
    try:
        return runner.wait(args.timeout, stall_s=stall_s, progress=lambda: progress.last_state)
    except RunnerTimeout as exc:
        why = (f'no slot was closed for {stall_s:.0f} s (a node died or hangs?)' if exc.stalled
               else f'the mission did not finish within {args.timeout:.0f} s (--timeout)')
        raise DemoError(f'{why}; stopped it. Last output:\n{runner.tail()}') from None
    except KeyboardInterrupt:
        runner.stop()
        raise


def fly(args, recording_path: str) -> dict:
    """Run the mission with a recorder up; returns run facts; raises DemoError on failure."""
    recorder = MissionRecorder(recording_path, args.drones)
    runner = None
    try:
        runner = MissionRunner(launch_arguments(args),
                               stream=None if args.quiet else sys.stdout)
        recorder.open_gate()
        rc = supervise(runner, args, recorder.progress)
        wall = time.monotonic() - runner.started
        recorder.drain(args.episodes)
    finally:
        if runner is not None:
            runner.kill()
        counts = recorder.close()
    progress = recorder.progress
    if not progress.complete(args.episodes):
        missing = [e for e in range(args.episodes) if e not in progress.done_steps]
        silent = [t for t in recorder.topics if not counts.get(t)]
        why = (f'the launch runner exited with status {rc}' if rc != 0 else
               f'the runner exited cleanly but the recording lacks the end of episode(s) '
               f'{missing or "?"} (final global state or rewards)')
        raise DemoError(f'the mission failed: {why}' +
                        (f'; nothing was recorded on {silent}' if silent else '') +
                        f'. Recording: {recording_path}. Last output:\n' + runner.tail())
    # Every episode was flown and recorded; a non-zero status now is a node that did not
    # shut down cleanly: said, and kept in the summary, but the mission's results stand.
    problems = [line for line in runner.lines[-60:] if '[ERROR]' in line] if rc != 0 else []
    return {'runner_exit_status': rc, 'wall_s': wall, 'message_counts': counts,
            'shutdown_problems': problems}


# ------------------------------------------------------------------------------ main

def write_report(args, files: dict, params: dict, facts: dict) -> dict:
    """summary.json, maps.png and convergence.png from the recording; the summary."""
    from smog_drone_sim.plume import scenario_from
    scenario = scenario_from(params['scenario'] or '')
    try:
        recording = report.read_recording(files['recording'])
        report.check_complete(recording, args.episodes, scenario.grid)
    except report.RecordingError as exc:
        raise DemoError(f"{exc} (the recording: {files['recording']})") from None
    if recording.skipped:
        print(f'{PREFIX} warning: left out {len(recording.skipped)} recorded message(s) the '
              'nodes would refuse:\n  ' + '\n  '.join(recording.skipped[:10]),
              file=sys.stderr, flush=True)
    mission = {'mode': args.mode, 'n_drones': args.drones, 'episodes': args.episodes,
               'seed': args.seed, 'time_scale': args.time_scale, 'scenario': scenario.name,
               'vehicle': args.vehicle}
    summary = report.summarize(recording, scenario.truth, params, mission, facts)
    summary['files'] = {k: os.path.basename(v) for k, v in files.items()}
    with open(files['summary'], 'w') as f:
        json.dump(summary, f, indent=1)
    plots.draw(files['maps'], files['convergence'], recording, scenario.truth, summary)
    return summary


def run(args) -> int:
    isolate_ros_graph(os.environ)   # the recorder here and the mission's nodes: one graph
    out = os.path.abspath(args.out)
    os.makedirs(out, exist_ok=True)
    files = {k: os.path.join(out, v) for k, v in
             [('recording', 'mission.mcap'), ('summary', 'summary.json'),
              ('maps', 'maps.png'), ('convergence', 'convergence.png')]}
    for f in files.values():         # nothing stale from an earlier run can pass for this one
        if os.path.exists(f):
            os.remove(f)
    print(f"{PREFIX} {args.drones} drones ({args.vehicle}), policy {args.mode}, "
          f"{args.episodes} episode(s), "
          f"seed {args.seed}; ROS_DOMAIN_ID {os.environ['ROS_DOMAIN_ID']}, discovery "
          f"localhost only; recording to {files['recording']}", flush=True)

    try:   # before flying: a launch file or workspace at fault fails at once
        params = assimilator_parameters(launch_arguments(args))
    except launcher.LaunchError as exc:
        raise DemoError(f'the mission launch file: {exc}') from None
    ran = fly(args, files['recording'])
    summary = write_report(args, files, params, {
        'ros_domain_id': int(os.environ['ROS_DOMAIN_ID']),
        'runner_exit_status': ran['runner_exit_status'],
        'shutdown_problems': ran['shutdown_problems'], 'wall_s': round(ran['wall_s'], 2),
        'recorded_messages': dict(sorted(ran['message_counts'].items()))})

    counts = ran['message_counts']
    print(f"{PREFIX} mission done in {ran['wall_s']:.1f} s; recorded {sum(counts.values())} "
          f"messages on {sum(1 for v in counts.values() if v)} topics")
    print(f"  recording    {files['recording']}  (MCAP, ros2msg/cdr: Foxglove, ros2 bag info)")
    print(f"  summary      {files['summary']}")
    print(f"  maps         {files['maps']}")
    print(f"  convergence  {files['convergence']}")
    if ran['runner_exit_status'] != 0:
        print(f"{PREFIX} warning: the mission finished and was recorded, but the launch runner "
              f"exited with status {ran['runner_exit_status']} while shutting the nodes "
              'down:\n  ' + '\n  '.join(ran['shutdown_problems'] or ['(no error lines)']),
              file=sys.stderr, flush=True)
    print(report.result_line(summary['episodes']), flush=True)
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
