"""Bring the mission up through the shared mission runner (smog_bringup.runner) and watch it
from an rclpy node."""
from __future__ import annotations

import os
import subprocess
import threading
import time
from collections import defaultdict

import rclpy
from rclpy.executors import SingleThreadedExecutor

from smog_bringup.recorder import after_publishers
from smog_bringup.runner import MissionRunner
from smog_common.qos import OBSERVER
from smog_common.topics import GLOBAL_STATE
from smog_msgs.msg import EpisodeStart, GlobalState, Observation, RewardSplit, Waypoint


def mission_topics(n_drones: int) -> list:
    """(topic, type, QoS) of the slot protocol, for drones drone_0 .. n-1."""
    topics = [('/smog/global_state', GlobalState), ('/smog/rewards', RewardSplit),
              ('/smog/episode_start', EpisodeStart)]
    for i in range(n_drones):
        topics += [(f'/drone_{i}/waypoint', Waypoint), (f'/drone_{i}/observation', Observation)]
    return [(topic, kind, OBSERVER) for topic, kind in topics]


class Observer:
    """Records every distinct message (every one with `repeats`) of some topics (default: the
    mission's), in arrival order, on a background executor."""

    count = 0

    def __init__(self, n_drones: int, topics=None, name='mission_observer', repeats=False):
        if not rclpy.ok():
            rclpy.init()
        Observer.count += 1
        self.node = rclpy.create_node(f'{name}_{os.getpid()}_{Observer.count}')
        self.lock = threading.Lock()
        self.log = defaultdict(list)
        self.seen = defaultdict(set)
        self.repeats = repeats
        watched = topics or mission_topics(n_drones)
        for topic, kind, profile in watched:
            if topic != GLOBAL_STATE:
                self._subscribe(topic, kind, profile)
        # The global state last, once the rest have publishers: episode 0 waits for it.
        gate = [t for t in watched if t[0] == GLOBAL_STATE]
        self.opening = after_publishers(
            self.node, [t for t, _, _ in watched if t != GLOBAL_STATE],
            lambda: self._subscribe(*gate[0]), timeout_s=120) if gate else None
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def _subscribe(self, topic, kind, profile):
        self.node.create_subscription(kind, topic, lambda m, t=topic: self._add(t, m), profile)

    def _add(self, topic, msg):
        # Senders re-send until the protocol moves on (at-least-once): a re-send is the same
        # message, recorded once unless `repeats`. (Not by its CDR bytes: padding is not
        # always zeroed; repr shows every field, NaN included.)
        text = repr(msg)
        with self.lock:
            if self.repeats or text not in self.seen[topic]:
                self.seen[topic].add(text)
                self.log[topic].append(msg)

    def get(self, topic):
        with self.lock:
            return list(self.log[topic])

    def wait_for(self, predicate, timeout, what, progress=None):
        """Until predicate(self); AssertionError after `timeout` s, counted from the last
        change of progress() when given (e.g. how many states were seen: a loaded machine
        is slower, not stalled), else from now."""
        last, mark = time.monotonic(), progress() if progress else None
        while not predicate(self):
            now = time.monotonic()
            if progress is not None and progress() != mark:
                last, mark = now, progress()
            if now - last > timeout:
                raise AssertionError(f'timed out after {timeout} s '
                                     f'{"without progress " if progress else ""}waiting for '
                                     f'{what}')
            time.sleep(0.05)

    def close(self):
        if self.opening is not None:
            self.opening.cancel()
        self.executor.shutdown()
        self.thread.join(10)
        self.node.destroy_node()


class Mission(MissionRunner):
    """The mission launch file run by the shared mission runner, as a user would run it."""

    def __init__(self, **arguments):
        # The observer subscribes to the global state: episode 0 waits for it too.
        super().__init__({'viewers': 1, **arguments})

    def children(self) -> list[int]:
        out = subprocess.run(['pgrep', '-P', str(self.pid)], capture_output=True, text=True)
        return [int(p) for p in out.stdout.split()]
