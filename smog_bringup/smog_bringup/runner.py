"""The mission runner: smog's launch runner (``python -m smog_bringup.launch_main``) as a
subprocess, as `make demo`, the mission tests and bench-ros run it.

    isolate_ros_graph()                       # this process and the mission: a private graph
    progress = Progress()                     # an observer node feeds it every global state
    runner = MissionRunner({'n_drones': 3, 'viewers': 1}, stream=sys.stdout)
    try:
        status = runner.wait(timeout=600, stall_s=STALL_S, progress=progress)
    finally:                                  # RunnerTimeout: it was stopped (.reason: why)
        runner.kill()
    runner.failures()                         # [(process, its FATAL line)]: failed to start

The runner is in a session of its own, so a terminal's Ctrl-C reaches only the caller, which
decides how to stop it (stop(): SIGINT, on which the launch runner stops its nodes, then
SIGKILL). Its stdout and stderr are read as one stream, kept line by line (``lines``) and
copied to ``stream`` when given.

The stall watchdog sees the mission's progress where the global state is: a new
(episode, step) key of /smog/global_state in an observer node of the caller's (the demo's
recorder, fly_benchmark_mission's observer) fed to a Progress. Repeats (at-least-once
resends, a restarted assimilator's journal) are no progress. The clock starts with the
runner, so start-up counts: STALL_S is above the assimilator's 60 s wait for its fleet.
"""
from __future__ import annotations

import itertools
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Mapping, MutableMapping
from typing import Optional, TextIO

from smog_common import topics
from smog_common.domain import claim_domain

from . import launch_main
from .launcher.supervision import FAILED

__all__ = ['MissionRunner', 'Progress', 'RunnerTimeout', 'STALL_S', 'isolate_ros_graph',
           'fly_benchmark_mission']

_POLL_S = 0.1
# Default stall limit, s: a slot at time scale 0 takes well under a second, and the
# assimilator waits at most 60 s for its fleet before episode 0.
STALL_S = 120.0


def isolate_ros_graph(environ: MutableMapping[str, str] = os.environ) -> MutableMapping[str, str]:
    """Confine ROS 2 to this machine and a domain of its own, in ``environ`` (in place).

    Keeps its ROS_DOMAIN_ID, or sets one no other smog process here holds (domain.py: 1-101,
    clear of the default 0); automatic discovery on localhost only, no static peers. Called on
    os.environ before rclpy starts, it puts this process's nodes and the mission's (which
    inherit it) on one graph.
    """
    if not environ.get('ROS_DOMAIN_ID'):
        environ['ROS_DOMAIN_ID'] = str(claim_domain())
    environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    environ.pop('ROS_STATIC_PEERS', None)
    return environ


class RunnerTimeout(Exception):
    """MissionRunner.wait gave up on the mission and stopped it; reason: why, in a line."""

    def __init__(self, message: str, *, reason: str, stalled: bool, status: int):
        super().__init__(message)
        self.reason, self.stalled, self.status = reason, stalled, status


class Progress:
    """When the mission last made progress, and where: the last global-state key
    (episode, step) seen for the first time. Thread-safe (fed by an executor's thread, read
    by the watchdog)."""

    def __init__(self, clock: Callable[[], float] = time.monotonic):
        self._clock = clock
        self._lock = threading.Lock()
        self._seen: set[tuple[int, int]] = set()
        self.since = clock()                  # when the last new key came (or the start)
        self.at: Optional[tuple[int, int]] = None

    def state(self, episode: int, step: int) -> bool:
        """Note a global state; True when its key is new (progress)."""
        key = (int(episode), int(step))
        with self._lock:
            if key in self._seen:
                return False
            self._seen.add(key)
            self.at, self.since = key, self._clock()
            return True

    def where(self) -> str:
        with self._lock:
            return ('before the first global state' if self.at is None
                    else f'at episode {self.at[0]} step {self.at[1]}')


class MissionRunner:
    """The launch runner started with ``arguments`` (name: value, passed as name:=value).

    launch_file: the launch file (default: smog_bringup's installed mission.launch.yaml);
    env: the runner's environment (default os.environ), Python output unbuffered;
    stream: where to copy the output as it comes (default: nowhere, only kept).
    """

    def __init__(self, arguments: Mapping[str, object] = (), *, launch_file: Optional[str] = None,
                 env: Optional[Mapping[str, str]] = None, stream: Optional[TextIO] = None):
        self.cmd = [sys.executable, '-m', 'smog_bringup.launch_main']
        self.cmd += [launch_file] if launch_file else []
        self.cmd += [f'{k}:={v}' for k, v in dict(arguments).items()]
        env = dict(os.environ if env is None else env)
        env.setdefault('PYTHONUNBUFFERED', '1')   # the nodes' lines as they print them
        # The runner's parameter files: ours to remove, even after a SIGKILL of the runner.
        self.params_dir = tempfile.mkdtemp(prefix='smog_launch_')
        env[launch_main.PARAMS_DIR_ENV] = self.params_dir
        self.lines: list[str] = []
        self.stream = stream
        self.started = self.last_output = time.monotonic()
        self.proc = subprocess.Popen(self.cmd, env=env, stdin=subprocess.DEVNULL,
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True, encoding='utf-8', errors='replace', bufsize=1,
                                     start_new_session=True)
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self):
        for line in self.proc.stdout:
            self.lines.append(line.rstrip('\n'))
            self.last_output = time.monotonic()
            if self.stream is not None:
                self.stream.write(line)
                self.stream.flush()

    @property
    def pid(self) -> int:
        return self.proc.pid

    @property
    def output(self) -> str:
        return '\n'.join(self.lines)

    def tail(self, n: int = 60) -> str:
        return '\n'.join(self.lines[-n:])

    def poll(self) -> Optional[int]:
        return self.proc.poll()

    def failures(self) -> list[tuple[str, str]]:
        """(process, its FATAL line) of each process the launch runner says failed to start."""
        return [(m['name'], m['why']) for m in map(FAILED.search, self.lines) if m]

    def refused(self) -> list[str]:
        """What the launch runner refused before starting any process (exit status 2: a
        wrong file or argument, a node's parameters out of range), one line each."""
        mark = launch_main.ERROR
        return [line[len(mark):] for line in self.lines if line.startswith(mark)]

    def wait(self, timeout: Optional[float] = None, *, stall_s: Optional[float] = None,
             progress: Optional[Progress] = None, grace: float = 30.0) -> int:
        """The runner's exit status, once it has exited and its output is read.

        A watchdog: a runner still running ``timeout`` s after its start, or ``stall_s`` s
        after the last progress (a new key in ``progress``; without one, a new line of
        output), is stopped (stop(grace)) and RunnerTimeout raised.
        """
        while self.proc.poll() is None:
            now = time.monotonic()
            if timeout is not None and now - self.started > timeout:
                self._give_up(f'did not finish within {timeout:g} s', False, grace)
            since = self.last_output if progress is None else progress.since
            if stall_s is not None and now - since > stall_s:
                where = 'with no output' if progress is None else progress.where()
                self._give_up(f'stalled {where} for {stall_s:g} s', True, grace)
            time.sleep(_POLL_S)
        return self._reap(None)

    def _give_up(self, reason: str, stalled: bool, grace: float):
        status = self.stop(grace)
        raise RunnerTimeout(f'the mission {reason}; stopped it (exit status {status}). Last '
                            'output:\n' + self.tail(), reason=reason, stalled=stalled,
                            status=status)

    def interrupt(self):
        """SIGINT, as Ctrl-C would: the launch runner stops its nodes and exits."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)

    def stop(self, grace: float = 30.0) -> int:
        """SIGINT, then SIGKILL after ``grace`` s; the exit status.

        No SIGTERM step: the launch runner treats it as a second Ctrl-C and ignores it. Its
        own escalation (SIGTERM, SIGKILL to the nodes) takes 10 s with the default timeouts.
        """
        self.interrupt()
        try:
            return self._reap(grace)
        except subprocess.TimeoutExpired:
            self.kill()
            return self._reap(None)

    def kill(self):
        """SIGKILL the runner's session if it still runs (its nodes, in sessions of their
        own, die with it: the launch runner has the kernel kill them when it dies)."""
        if self.proc.poll() is None:   # never signal a reaped pid: it may be reused
            try:
                os.killpg(self.proc.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        self._reap(None)

    def _reap(self, timeout: Optional[float]) -> int:
        status = self.proc.wait(timeout=timeout)
        self._reader.join(timeout=5)
        shutil.rmtree(self.params_dir, ignore_errors=True)
        return status


def fly_benchmark_mission(arguments: Mapping[str, object], *, timeout: float, what: str,
                          observe=(), stall_s: float = STALL_S) -> float:
    """A benchmark's mission, flown to its end: returns its wall time (s). observe:
    (message type, topic, callback) subscriptions of an rclpy node of this process, spun
    while it flies (reliable, transient local, deep: a late joiner misses nothing; the
    caller has initialised rclpy). When it observes the global state, that is the stall
    watchdog's progress too (no new state for stall_s s ends the mission); without, only
    `timeout` applies. A mission that fails, stalls or runs past `timeout` ends the script
    (SystemExit) with the reason and the tail of its output, `what` naming it."""
    node = ex = spin = progress = None
    if observe:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        from smog_common.qos import OBSERVER
        node = rclpy.create_node(f'{what.replace("-", "_")}_observer_{next(_observers)}')
        for msg_type, topic, callback in observe:
            if topic == topics.GLOBAL_STATE:
                progress = progress or Progress()
                callback = _noting(progress, callback)
            node.create_subscription(msg_type, topic, callback, OBSERVER)
        ex = SingleThreadedExecutor()
        ex.add_node(node)
        spin = threading.Thread(target=ex.spin, daemon=True)
        spin.start()
    t0 = time.perf_counter()
    runner = MissionRunner(arguments)
    try:
        rc = runner.wait(timeout=timeout, stall_s=stall_s if progress else None,
                         progress=progress)
    except RunnerTimeout as exc:
        raise SystemExit(f'{what}: {exc}') from None
    finally:
        runner.kill()
    wall = time.perf_counter() - t0
    if node is not None:
        time.sleep(0.5)   # the last messages still in flight
        ex.shutdown()
        # Joined before the node goes: a spin thread still inside rcl when the interpreter
        # exits aborts the process ("terminate called without an active exception").
        spin.join(timeout=5.0)
        node.destroy_node()
    if rc != 0:
        failed = ''.join(f'\n  {name} failed to start: {why}' for name, why in runner.failures())
        raise SystemExit(f'{what}: the mission failed ({rc}){failed}\n{runner.tail(40)}')
    return wall


def _noting(progress: Progress, callback):
    def noted(m):
        progress.state(m.episode, m.step)
        callback(m)
    return noted


_observers = itertools.count()
