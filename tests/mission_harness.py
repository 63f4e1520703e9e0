"""Bring the mission up through the launch runner and watch it from an rclpy node."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections import defaultdict

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from smog_msgs.msg import EpisodeStart, GlobalState, Observation, RewardSplit, Waypoint

# Deep reliable queues: the observer must see every message, however busy the machine.
WATCH = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                   durability=DurabilityPolicy.TRANSIENT_LOCAL)


class Observer:
    """Records every mission message, in arrival order, on a background executor."""

    count = 0

    def __init__(self, n_drones: int):
        if not rclpy.ok():
            rclpy.init()
        Observer.count += 1
        self.node = rclpy.create_node(f'mission_observer_{os.getpid()}_{Observer.count}')
        self.lock = threading.Lock()
        self.log = defaultdict(list)
        topics = [('/smog/global_state', GlobalState), ('/smog/rewards', RewardSplit),
                  ('/smog/episode_start', EpisodeStart)]
        for i in range(n_drones):
            topics += [(f'/drone_{i}/waypoint', Waypoint), (f'/drone_{i}/observation', Observation)]
        for topic, kind in topics:
            self.node.create_subscription(kind, topic, lambda m, t=topic: self._add(t, m), WATCH)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def _add(self, topic, msg):
        with self.lock:
            self.log[topic].append(msg)

    def get(self, topic):
        with self.lock:
            return list(self.log[topic])

    def wait_for(self, predicate, timeout, what):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate(self):
                return
            time.sleep(0.05)
        raise AssertionError(f'timed out after {timeout} s waiting for {what}')

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()


class Mission:
    """The mission launch file run by smog_bringup's launch runner, as a user would run it."""

    def __init__(self, **arguments):
        cmd = [sys.executable, '-m', 'smog_bringup.launch_main']
        # The observer subscribes to the global state: episode 0 waits for it too.
        cmd += [f'{k}:={v}' for k, v in {'viewers': 1, **arguments}.items()]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True, start_new_session=True)
        self.lines = []
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self):
        for line in self.proc.stdout:
            self.lines.append(line.rstrip('\n'))

    @property
    def output(self) -> str:
        return '\n'.join(self.lines)

    def wait(self, timeout):
        try:
            return self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.kill()
            raise AssertionError(f'mission still running after {timeout} s:\n{self.output[-4000:]}')

    def children(self) -> list[int]:
        out = subprocess.run(['pgrep', '-P', str(self.proc.pid)], capture_output=True, text=True)
        return [int(p) for p in out.stdout.split()]

    def interrupt(self):
        self.proc.send_signal(signal.SIGINT)

    def kill(self):
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()
        self.reader.join(timeout=5)
