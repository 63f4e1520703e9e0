"""smog demo (`make demo`): the 3-drone mission over ROS 2, recorded, summarised and drawn.

    python -m smog_bringup.demo [--mode greedy_variance] [--episodes 1] [--seed 0] [--out out/demo]

Runs the mission launch file once through the mission runner (runner.py: smog's launch
runner as a subprocess; its prefixed output is streamed here) while an in-process rclpy
Recorder writes every mission topic to OUT/mission.mcap, with the mission and its parameters
as metadata. After the runner exits and the recording is closed,
replay.write_recording_report (the same function as `python -m smog_bringup.replay
OUT/mission.mcap`) computes everything else from that recording (and, it being a simulation,
from the scenario's truth):
  OUT/summary.json     per episode: slots, final MAE(x_a) and MAE(x_b) vs the truth, distance
                       flown and rewards per drone, lost drones, scheme, bias, alpha, delta, seed
  OUT/maps.png         truth, background x_b, final analysis x_a with the drones' tracks,
                       posterior variance
  OUT/convergence.png  MAE(x_a) per slot and the team reward per slot
  OUT/analysis.tif     the last episode's final analysis x_a (ppm), GeoTIFF, and
  OUT/variance.tif     its posterior variance (ppm^2): a Transverse Mercator CRS centred at the
                       mission's map_origin, each pixel centre at its cell centre's lon/lat
  OUT/tracks.geojson   the last episode's tracks (a LineString per drone: its sensed cells) and
                       readings (a Point each: drone, episode, step, cell, ppm), WGS-84 lon/lat
The geo-referenced ones (geo_outputs.py) put the map at the launch file's map_origin argument
(ArduPilot's CMAC field by default; recorded in the MISSION record): where SITL vehicles fly
it, and where simulated drones, which fly in the map frame only, nominally do.
The scheme is read from the recorded rewards; bias, alpha, delta, K, v0, the budgets and the
scenario are the assimilator's parameters as the launch file resolves them: its config file
(assimilator.yaml), then the launch file's own values, which set alpha and delta (launch
arguments the demo leaves at their defaults).
The ROS graph is private: ROS_DOMAIN_ID, unless set, is one no other smog process here holds,
discovery is localhost only; episode 0 waits until the recorder has discovered the global state.
A node that fails to start (a FATAL line, see launcher/supervision.py) ends the mission at
once, named with its reason; a mission that closes no slot (no new global state) for
--stall-s s is stopped, said where it stalled.
Exit status 0 on success (a node that fails to shut down after a complete, recorded mission
is a warning), 1 when the mission or its recording fails, 2 on bad arguments, 130 when
interrupted (SIGINT, SIGTERM, SIGHUP: the mission is stopped and the partial recording closed).
"""
from __future__ import annotations

import argparse
import collections
import math
import os
import shutil
import signal
import sys
import threading
import time

from smog_common import keystore, topics
from smog_common.mission import MissionConfig, grid_size
from smog_planner.planners.policies import POLICY_NAMES

from . import launch_main, launcher, replay, report
from .runner import STALL_S, MissionRunner, Progress, RunnerTimeout, isolate_ros_graph

_M = MissionConfig()   # the mission's defaults, the launch file's too (tests/test_params.py)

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
    p.add_argument('--seed', type=int, default=_M.seed, help=f'mission seed (default {_M.seed})')
    p.add_argument('--out', default=os.path.join('out', 'demo'),
                   help='output folder (default out/demo)')
    p.add_argument('--drones', type=int, default=_M.n_drones, help=f'fleet size (default '
                   f'{_M.n_drones}); over 8 the drones and policies run composed, in one '
                   'process (sim only)')
    p.add_argument('--checkpoint', default='', help='C51 checkpoint for --mode greedy')
    p.add_argument('--time-scale', type=float, default=0.0,
                   help='simulated seconds per wall-clock second; 0 = as fast as possible '
                   '(default), 1 = real time')
    p.add_argument('--timeout', type=float, default=1800.0,
                   help='give up after this many seconds (default 1800)')
    p.add_argument('--stall-s', type=float, default=None,
                   help=f'give up on a mission that closes no slot for this many seconds '
                   f'(default {STALL_S:.0f} s + 150 s x time-scale: a slot\'s longest flight '
                   'and hover)')
    p.add_argument('--vehicle', default='sim', choices=('sim', 'sitl'),
                   help='sim: simulated drones (default); sitl: one ArduPilot Copter SITL '
                   'instance per drone, flown by mavlink_bridge (docs/ardupilot.md)')
    p.add_argument('--sitl-binary', default='', help='--vehicle sitl: the arducopter binary '
                   '(default: $SMOG_SITL_BINARY, else arducopter on PATH)')
    p.add_argument('--sitl-instance-base', type=int, default=0,
                   help='--vehicle sitl: drone i is SITL instance base + i (default 0)')
    p.add_argument('--budget', type=float, default=None,
                   help=f'flight budget per drone, m (default: the launch file\'s, {_M.budgets:g})')
    p.add_argument('--grid', type=grid_size, default=None, metavar='WIDTHxHEIGHT',
                   help=f'the mission\'s grid in cells (default: the launch file\'s, '
                   f'{_M.grid_width}x{_M.grid_height}); the scenario is made on it')
    p.add_argument('--resolution', type=float, default=None, metavar='M',
                   help=f'm between cell centres (default: the launch file\'s, {_M.resolution:g})')
    p.add_argument('--quiet', action='store_true', help="don't stream the nodes' output")
    p.add_argument('--keystore', default='', help='the mission keystore (default: a fresh one '
                   'in OUT/keystore, made for the run; python -m smog_common.keystore)')
    p.add_argument('--insecure', action='store_true', help='sign and check nothing (any node '
                   'on the network can steer the mission: docs/security.md)')
    a = p.parse_args(argv)
    if a.episodes < 1:
        p.error('--episodes must be >= 1')
    if a.drones < 1:
        p.error('--drones must be >= 1')
    if a.drones > 8 and a.vehicle == 'sitl':
        p.error('--vehicle sitl flies a process per drone, up to 8 (--drones)')
    if a.mode == 'greedy' and not a.checkpoint:
        p.error('--mode greedy (the learned policy) needs --checkpoint FILE')
    if a.time_scale < 0 or a.timeout <= 0:
        p.error('--time-scale must be >= 0 and --timeout > 0')
    if a.stall_s is None:
        a.stall_s = STALL_S + 150.0 * a.time_scale
    if not a.stall_s > 0:
        p.error('--stall-s must be > 0')
    if a.budget is not None and not a.budget > 0:
        p.error('--budget must be > 0')
    if a.resolution is not None and not (math.isfinite(a.resolution) and a.resolution > 0):
        p.error('--resolution must be > 0 m')
    if a.vehicle == 'sitl' and a.time_scale:
        p.error('--time-scale is the simulated drones\'; SITL runs at its own speedup (10)')
    return a


def launch_arguments(args) -> dict:
    # viewers=1: episode 0 waits until the recorder has discovered the global state.
    arguments = {'n_drones': args.drones, 'mode': args.mode, 'episodes': args.episodes,
                 'seed': args.seed, 'time_scale': args.time_scale, 'viewers': 1,
                 'security': 'false' if args.insecure else 'true', 'keystore': args.keystore}
    if args.checkpoint:
        arguments['checkpoint'] = os.path.abspath(args.checkpoint)
    if args.budget is not None:
        arguments['budget'] = args.budget
    if args.grid is not None:
        arguments.update(grid_width=args.grid[0], grid_height=args.grid[1])
    if args.resolution is not None:
        arguments['resolution'] = args.resolution
    if args.vehicle == 'sitl':
        arguments.update(vehicle='sitl', sitl_instance_base=args.sitl_instance_base,
                         sitl_binary=os.path.abspath(args.sitl_binary) if args.sitl_binary
                         else '')
    return arguments


# ------------------------------------------------------------------------------ flying

class Completeness:
    """What the recorder has seen of the slot protocol: when the recording is whole, and the
    watchdog's progress (a new global-state key)."""

    def __init__(self):
        from smog_msgs.msg import GlobalState, RewardSplit
        self._types = {topics.GLOBAL_STATE: GlobalState, topics.REWARDS: RewardSplit}
        self.lock = threading.Lock()
        self.done_steps: dict[int, int] = {}              # episode -> last step (done)
        self.rewards: dict[int, set] = collections.defaultdict(set)
        self.progress = Progress()

    def __call__(self, topic, data, _log_time):
        if topic not in self._types:
            return
        from rclpy.serialization import deserialize_message
        try:
            m = deserialize_message(data, self._types[topic])
        except Exception:   # forged bytes are the report's to count, not ours
            return
        with self.lock:
            if topic == topics.REWARDS:
                self.rewards[m.episode].add(m.step)
                return
            self.progress.state(m.episode, m.step)
            if m.done:
                self.done_steps[m.episode] = m.step

    def complete(self, episodes: int) -> bool:
        with self.lock:
            return all(e in self.done_steps and
                       self.rewards[e] >= set(range(1, self.done_steps[e] + 1))
                       for e in range(episodes))


class MissionRecorder:
    """The mission topics recorded by an rclpy Recorder node, spun on a thread of its own;
    the recording begins with metadata record replay.MISSION."""

    def __init__(self, path: str, n_drones: int, described: dict):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        from .recorder import McapRecorder, Recorder, mission_topics
        # Our own SIGINT handling (KeyboardInterrupt in the main thread), not rclpy's: on
        # Ctrl-C the runner must be stopped and the recording closed, not the context shut
        # under the spinner.
        rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
        every = mission_topics(n_drones)
        self.topics = [t for t, _, _ in every]
        self.seen = Completeness()
        # The global state last (see recorder.after_publishers).
        (self.gate,) = [t for t in every if t[0] == topics.GLOBAL_STATE]
        recording = McapRecorder(path)
        recording.add_metadata(replay.MISSION, described)
        self.node = Recorder(recording, [t for t in every if t is not self.gate],
                             node_name=f'smog_demo_recorder_{os.getpid()}',
                             on_message=self.seen)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.spinner = threading.Thread(target=self.executor.spin, daemon=True)
        self.spinner.start()
        self.opening = None   # the gate's thread (open_gate)

    def open_gate(self, timeout_s: float = 60.0):
        """Subscribe the global state once every other topic has a publisher (or after
        timeout_s, with a warning), on a thread, while the mission starts."""
        from .recorder import after_publishers

        def warn(missing):
            print(f'{PREFIX} warning: recording without publishers on {missing}',
                  file=sys.stderr, flush=True)
        self.opening = after_publishers(self.node, [t for t in self.topics if t != self.gate[0]],
                                        lambda: self.node.record(*self.gate),
                                        timeout_s=timeout_s, on_timeout=warn)

    def drain(self, episodes: int, timeout: float = 10.0):
        # The recorder may still be draining its queues when the nodes are gone.
        deadline = time.monotonic() + timeout
        while not self.seen.complete(episodes) and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.2)

    def stop(self) -> dict:
        """Stop recording; the message count per topic."""
        if self.opening is not None:
            self.opening.cancel()
        self.executor.shutdown()
        self.spinner.join(timeout=10)
        return dict(self.node.recording.counts)

    def close(self, facts: dict):
        """Finish the file (metadata record replay.RUN last) and the node."""
        import rclpy
        self.node.recording.add_metadata(replay.RUN, replay.run_record(facts))
        self.node.close()
        self.node.destroy_node()
        rclpy.try_shutdown()


def supervise(runner: MissionRunner, args, progress: Progress) -> int:
    """The runner's exit status; DemoError when it overstays (stopped), KeyboardInterrupt
    after stopping it."""
    try:
        return runner.wait(args.timeout, stall_s=args.stall_s, progress=progress)
    except RunnerTimeout as exc:
        why = (f'{exc.reason} (--stall-s: a node died or hangs?)' if exc.stalled
               else f'did not finish within {args.timeout:g} s (--timeout)')
        raise DemoError(f'the mission {why}; stopped it. Last output:\n{runner.tail()}') \
            from None
    except KeyboardInterrupt:
        runner.stop()
        raise


def fly(args, recording_path: str, described: dict) -> dict:
    """Run the mission with a recorder up, and close the recording with the run's facts;
    returns them; raises DemoError on failure."""
    recorder = MissionRecorder(recording_path, args.drones, described)
    runner, rc, wall, counts = None, None, None, {}
    try:
        runner = MissionRunner(launch_arguments(args),
                               stream=None if args.quiet else sys.stdout)
        recorder.open_gate()
        rc = supervise(runner, args, recorder.seen.progress)
        wall = time.monotonic() - runner.started
        if not runner.failures():    # a node that failed to start: nothing is in flight
            recorder.drain(args.episodes)
    finally:
        if runner is not None:
            runner.kill()
        counts = recorder.stop()
        # Every episode flown and recorded, a non-zero status is a node that did not shut
        # down cleanly: said, and kept in the summary, but the mission's results stand.
        problems = [line for line in runner.lines[-60:] if '[ERROR]' in line] \
            if runner is not None and rc else []
        facts = {'ros_domain_id': int(os.environ['ROS_DOMAIN_ID']), 'runner_exit_status': rc,
                 'shutdown_problems': problems,
                 'wall_s': None if wall is None else round(wall, 2),
                 'recorded_messages': dict(sorted(counts.items()))}
        recorder.close(facts)
    if not recorder.seen.complete(args.episodes):
        seen = recorder.seen
        missing = [e for e in range(args.episodes) if e not in seen.done_steps]
        silent = [t for t in recorder.topics if not counts.get(t)]
        failed, refused = runner.failures(), runner.refused()
        why = ('; '.join(f'{name} failed to start: {line}' for name, line in failed) if failed
               else 'the launch refused it: ' + '; '.join(refused) if refused
               else f'the launch runner exited with status {rc}' if rc != 0 else
               f'the runner exited cleanly but the recording lacks the end of episode(s) '
               f'{missing or "?"} (final global state or rewards)')
        raise DemoError(f'the mission failed: {why}' +
                        (f'; nothing was recorded on {silent}' if silent else '') +
                        f'. Recording: {recording_path}. Last output:\n' + runner.tail())
    return facts


# ------------------------------------------------------------------------------ main

def run(args) -> int:
    isolate_ros_graph(os.environ)   # the recorder here and the mission's nodes: one graph
    out = os.path.abspath(args.out)
    os.makedirs(out, exist_ok=True)
    recording = os.path.join(out, 'mission.mcap')
    for f in [recording] + [os.path.join(out, name) for name in replay.OUTPUTS.values()]:
        if os.path.exists(f):       # nothing stale from an earlier run can pass for this one
            os.remove(f)
    print(f"{PREFIX} {args.drones} drones ({args.vehicle}), policy {args.mode}, "
          f"{args.episodes} episode(s), "
          f"seed {args.seed}; ROS_DOMAIN_ID {os.environ['ROS_DOMAIN_ID']}, discovery "
          f"localhost only; recording to {recording}", flush=True)

    if args.keystore:
        args.keystore = os.path.abspath(args.keystore)
    elif not args.insecure:   # the demo's own, fresh for each run
        args.keystore = os.path.join(out, 'keystore')
        shutil.rmtree(args.keystore, ignore_errors=True)
        mission_id = keystore.create(args.keystore, args.drones)
        print(f'{PREFIX} keystore {args.keystore} (mission {mission_id}): every protocol '
              'message is signed and checked', flush=True)
    else:
        print(f'{PREFIX} warning: --insecure: no message is signed or checked',
              file=sys.stderr, flush=True)
    try:   # before flying: a launch file or workspace at fault fails at once
        params = launch_main.assimilator_parameters(launch_arguments(args))
    except launcher.LaunchError as exc:
        raise DemoError(f'the mission launch file: {exc}') from None
    try:
        origin = list(launch_main.map_origin(launch_arguments(args)))
    except (launcher.LaunchError, ValueError) as exc:
        raise DemoError(f'the mission launch file: {exc}') from None
    mission = {'mode': args.mode, 'n_drones': args.drones, 'episodes': args.episodes,
               'seed': args.seed, 'time_scale': args.time_scale, 'vehicle': args.vehicle,
               'keystore': args.keystore, 'map_origin': origin}
    facts = fly(args, recording, replay.mission_record(mission, params))

    def warn(line):
        print(f'{PREFIX} warning: {line}', file=sys.stderr, flush=True)
    try:
        summary = replay.write_recording_report(recording, out, warn)
    except (OSError, replay.ReplayError) as exc:
        raise DemoError(f'the report of {recording}: {exc}') from None
    counts = facts['recorded_messages']
    print(f"{PREFIX} mission done in {facts['wall_s']:.1f} s; recorded {sum(counts.values())} "
          f"messages on {sum(1 for v in counts.values() if v)} topics")
    print(f"  recording    {recording}  (MCAP, ros2msg/cdr: Foxglove, ros2 bag info; "
          "python -m smog_bringup.replay writes this report from it)")
    print('\n'.join(replay.listing(summary, out)))
    if facts['runner_exit_status'] != 0:
        print(f"{PREFIX} warning: the mission finished and was recorded, but the launch runner "
              f"exited with status {facts['runner_exit_status']} while shutting the nodes "
              'down:\n  ' + '\n  '.join(facts['shutdown_problems'] or ['(no error lines)']),
              file=sys.stderr, flush=True)
    print(report.result_line(summary['episodes']), flush=True)
    gaps = report.problems(summary)
    if gaps:
        raise DemoError('the recording of the mission is incomplete: ' + '; '.join(gaps))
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
