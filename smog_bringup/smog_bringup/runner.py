"""The mission runner: smog's launch runner (``python -m smog_bringup.launch_main``) as a
subprocess, as `make demo`, the mission tests and bench-ros run it.

    isolate_ros_graph()                       # this process and the mission: a private graph
    runner = MissionRunner({'n_drones': 3, 'viewers': 1}, stream=sys.stdout)
    try:
        status = runner.wait(timeout=600, stall_s=60)   # RunnerTimeout: it was stopped
    finally:
        runner.kill()

The runner is in a session of its own, so a terminal's Ctrl-C reaches only the caller, which
decides how to stop it (stop(): SIGINT, on which the launch runner stops its nodes, then
SIGKILL). Its stdout and stderr are read as one stream, kept line by line (``lines``) and
copied to ``stream`` when given.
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

from . import launch_main

__all__ = ['MissionRunner', 'RunnerTimeout', 'isolate_ros_graph', 'fly_or_exit']

_POLL_S = 0.1


def isolate_ros_graph(environ: MutableMapping[str, str] = os.environ) -> MutableMapping[str, str]:
    """Confine ROS 2 to this machine and a domain of its own, in ``environ`` (in place).

    Keeps its ROS_DOMAIN_ID, or sets one derived from the pid (5-101, clear of the default 0);
    automatic discovery on localhost only, no static peers. Called on os.environ before rclpy
    starts, it puts this process's nodes and the mission's (which inherit it) on one graph.
    """
    if not environ.get('ROS_DOMAIN_ID'):
        environ['ROS_DOMAIN_ID'] = str(5 + os.getpid() % 97)
    environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    environ.pop('ROS_STATIC_PEERS', None)
    return environ


class RunnerTimeout(Exception):
    """MissionRunner.wait gave up on the mission and stopped it."""

    def __init__(self, message: str, *, stalled: bool, status: int):
        super().__init__(message)
        self.stalled, self.status = stalled, status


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

    def wait(self, timeout: Optional[float] = None, *, stall_s: Optional[float] = None,
             progress: Optional[Callable[[], float]] = None, grace: float = 30.0) -> int:
        """The runner's exit status, once it has exited and its output is read.

        A watchdog: a runner still running ``timeout`` s after its start, or ``stall_s`` s
        after the last progress (progress() returns the time.monotonic() of the last; by
        default the last line of output), is stopped (stop(grace)) and RunnerTimeout raised.
        """
        progress = progress or (lambda: self.last_output)
        while self.proc.poll() is None:
            now = time.monotonic()
            if timeout is not None and now - self.started > timeout:
                self._give_up(f'the mission did not finish within {timeout:g} s', False, grace)
            if stall_s is not None and now - progress() > stall_s:
                self._give_up(f'the mission made no progress for {stall_s:g} s', True, grace)
            time.sleep(_POLL_S)
        return self._reap(None)

    def _give_up(self, what: str, stalled: bool, grace: float):
        status = self.stop(grace)
        raise RunnerTimeout(f'{what}; stopped it (exit status {status}). Last output:\n'
                            + self.tail(), stalled=stalled, status=status)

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


def fly_or_exit(arguments: Mapping[str, object], *, timeout: float, what: str,
                observe=()) -> float:
    """A benchmark's mission, flown to its end: returns its wall time (s). observe:
    (message type, topic, callback) subscriptions of an rclpy node of this process, spun
    while it flies (reliable, transient local, deep: a late joiner misses nothing; the
    caller has initialised rclpy). A mission that fails or runs past `timeout` ends the
    script (SystemExit) with the reason and the tail of its output, `what` naming it."""
    node = ex = None
    if observe:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
        node = rclpy.create_node(f'{what.replace("-", "_")}_observer_{next(_observers)}')
        for msg_type, topic, callback in observe:
            node.create_subscription(msg_type, topic, callback, qos)
        ex = SingleThreadedExecutor()
        ex.add_node(node)
        threading.Thread(target=ex.spin, daemon=True).start()
    t0 = time.perf_counter()
    runner = MissionRunner(arguments)
    try:
        rc = runner.wait(timeout=timeout)
    except RunnerTimeout as exc:
        raise SystemExit(f'{what}: {exc}') from None
    finally:
        runner.kill()
    wall = time.perf_counter() - t0
    if node is not None:
        time.sleep(0.5)   # the last messages still in flight
        ex.shutdown()
        node.destroy_node()
    if rc != 0:
        raise SystemExit(f'{what}: the mission failed ({rc}):\n{runner.tail(40)}')
    return wall


_observers = itertools.count()
