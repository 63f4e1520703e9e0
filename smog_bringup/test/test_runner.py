"""Tests of the shared mission runner (smog_bringup.runner): the launch runner as a subprocess
with tiny executables (conftest.py) in place of the mission's nodes."""
import io
import signal
import sys
import threading
import time

import pytest

from smog_bringup.runner import MissionRunner, Progress, RunnerTimeout, isolate_ros_graph

TALKER = 'launch:\n- node: {pkg: fakepkg, exec: talker, output: screen}\n'


def _wait_for(runner, line, timeout=10.0):
    deadline = time.monotonic() + timeout
    while line not in runner.lines:
        assert runner.poll() is None, f'runner ended early:\n{runner.output}'
        assert time.monotonic() < deadline, f'no {line!r} within {timeout} s:\n{runner.output}'
        time.sleep(0.02)


def test_output_is_streamed_and_kept_and_sigint_stops_the_mission(prefix, launch_file):
    path = launch_file(TALKER)
    stream = io.StringIO()
    runner = MissionRunner(launch_file=path, stream=stream)
    try:
        _wait_for(runner, '[talker-1] ready')
        assert runner.stop(grace=10) == 0
    finally:
        runner.kill()
    assert runner.cmd == [sys.executable, '-m', 'smog_bringup.launch_main', path]
    assert '[talker-1] got SIGINT' in runner.lines
    assert '[talker-1] to stderr' in runner.lines     # stderr is kept too, in order
    assert any('process has finished cleanly' in line for line in runner.lines)
    assert stream.getvalue().splitlines() == runner.lines
    assert runner.output == '\n'.join(runner.lines) and runner.tail(1) == runner.lines[-1]


def test_arguments_are_passed_and_the_exit_status_returned(prefix, launch_file):
    path = launch_file("""
        launch:
        - arg: {name: word}
        - executable: {cmd: echo $(var word), output: screen}
    """)
    runner = MissionRunner({'word': 'hello'}, launch_file=path)
    assert runner.cmd[-1] == 'word:=hello'
    assert runner.wait(timeout=30) == 0
    assert '[echo-1] hello' in runner.lines
    wrong = MissionRunner({'nope': 1}, launch_file=path)
    assert wrong.wait(timeout=30) == 2
    assert 'unknown launch argument(s) nope' in wrong.output


def _feed(progress, keys, stop, period=0.05):
    """An observer's global states: keys, then the last one again and again (resends)."""
    for key in keys:
        progress.state(*key)
        time.sleep(period)
    while not stop.is_set():
        progress.state(*keys[-1])
        time.sleep(period)


def test_a_mission_that_stops_making_progress_is_stopped_by_the_watchdog(prefix, launch_file):
    progress, stop = Progress(), threading.Event()
    feeder = threading.Thread(target=_feed, args=(progress, [(0, 0), (0, 1), (0, 2)], stop))
    runner = MissionRunner(launch_file=launch_file(TALKER))
    feeder.start()
    started = time.monotonic()
    try:
        with pytest.raises(RunnerTimeout) as info:
            runner.wait(stall_s=1.0, progress=progress, grace=10)
    finally:
        stop.set()
        feeder.join()
        runner.kill()
    assert info.value.stalled and info.value.status == 0    # the talker ends on SIGINT
    assert info.value.reason == 'stalled at episode 0 step 2 for 1 s'
    assert str(info.value).startswith('the mission stalled at episode 0 step 2 for 1 s; '
                                      'stopped it (exit status 0). Last output:')
    assert '[talker-1] got SIGINT' in runner.lines
    assert time.monotonic() - started < 10


def test_progress_is_a_new_global_state_key():
    clock = iter(range(100)).__next__
    progress = Progress(clock)
    assert (progress.since, progress.where()) == (0, 'before the first global state')
    assert progress.state(0, 0) and progress.state(0, 1)
    assert not progress.state(0, 1) and not progress.state(0, 0)    # repeats
    assert progress.state(1, 0) and (progress.since, progress.at) == (3, (1, 0))
    assert progress.where() == 'at episode 1 step 0'


def test_without_an_observer_the_watchdog_watches_the_output(prefix, launch_file):
    runner = MissionRunner(launch_file=launch_file(TALKER))
    try:
        with pytest.raises(RunnerTimeout) as info:
            runner.wait(stall_s=1.0, grace=10)
    finally:
        runner.kill()
    assert info.value.stalled and info.value.reason == 'stalled with no output for 1 s'
    assert '[talker-1] ready' in str(info.value)            # with the last output
    # Progress made all along: never stalled, the timeout ends it.
    progress, stop = Progress(), threading.Event()
    feeder = threading.Thread(target=_feed, args=(progress, [(0, t) for t in range(200)], stop))
    busy = MissionRunner(launch_file=launch_file(TALKER))
    feeder.start()
    try:
        with pytest.raises(RunnerTimeout) as info:
            busy.wait(timeout=1.5, stall_s=0.5, progress=progress, grace=10)
    finally:
        stop.set()
        feeder.join()
        busy.kill()
    assert not info.value.stalled and info.value.reason == 'did not finish within 1.5 s'


def test_a_node_failing_at_start_up_is_named_with_its_reason(prefix, launch_file):
    runner = MissionRunner(launch_file=launch_file(
        'launch:\n- node: {pkg: fakepkg, exec: talker, output: screen}\n'
        '- node: {pkg: fakepkg, exec: fatal, output: screen}\n'))
    try:
        assert runner.wait(timeout=30) == 1
    finally:
        runner.kill()
    assert runner.failures() == [('fatal-2', '[FATAL] [FakeNode]: time_scale must be >= 0, '
                                             'got -1.0')]


def test_a_runner_that_does_not_stop_on_sigint_is_killed(prefix, launch_file, gone):
    # The launch runner waits 30 s before its SIGTERM to a node ignoring SIGINT; the runner's
    # grace is shorter: SIGKILL, and the node dies with the launch runner.
    runner = MissionRunner(launch_file=launch_file(
        'launch:\n- node: {pkg: fakepkg, exec: stubborn, output: screen, '
        'sigterm_timeout: 30.0}\n'))
    try:
        _wait_for(runner, '[stubborn-1] ready')
        with pytest.raises(RunnerTimeout) as info:
            runner.wait(timeout=0.5, grace=0.5)
    finally:
        runner.kill()
    assert info.value.status == -signal.SIGKILL
    pid = int(next(line for line in runner.lines if 'process started with pid' in line)
              .split('[')[-1].rstrip(']'))
    assert gone(pid)


def test_isolate_ros_graph_keeps_a_domain_and_confines_discovery():
    env = isolate_ros_graph({'ROS_STATIC_PEERS': '10.0.0.1', 'ROS_DOMAIN_ID': '',
                             'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'})
    assert 1 <= int(env['ROS_DOMAIN_ID']) <= 101
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST' and 'ROS_STATIC_PEERS' not in env
    assert isolate_ros_graph({'ROS_DOMAIN_ID': '42'})['ROS_DOMAIN_ID'] == '42'
