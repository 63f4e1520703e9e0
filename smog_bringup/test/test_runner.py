"""Tests of the shared mission runner (smog_bringup.runner): the launch runner as a subprocess
with tiny executables (conftest.py) in place of the mission's nodes."""
import io
import signal
import sys
import time

import pytest

from smog_bringup.runner import MissionRunner, RunnerTimeout, isolate_ros_graph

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


def test_a_silent_mission_is_stopped_by_the_stall_watchdog(prefix, launch_file):
    runner = MissionRunner(launch_file=launch_file(TALKER))
    started = time.monotonic()
    try:
        with pytest.raises(RunnerTimeout) as info:
            runner.wait(stall_s=1.0, grace=10)   # progress: the last line of output
    finally:
        runner.kill()
    assert info.value.stalled and info.value.status == 0    # the talker ends on SIGINT
    assert 'no progress for 1 s; stopped it (exit status 0)' in str(info.value)
    assert '[talker-1] ready' in str(info.value)            # with the last output
    assert time.monotonic() - started < 10
    # Progress the caller measures: never stalled while it says so.
    busy = MissionRunner(launch_file=launch_file(TALKER))
    try:
        with pytest.raises(RunnerTimeout) as info:
            busy.wait(timeout=1.5, stall_s=0.5, progress=time.monotonic, grace=10)
    finally:
        busy.kill()
    assert not info.value.stalled and 'did not finish within 1.5 s' in str(info.value)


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
    assert 5 <= int(env['ROS_DOMAIN_ID']) <= 101
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST' and 'ROS_STATIC_PEERS' not in env
    assert isolate_ros_graph({'ROS_DOMAIN_ID': '42'})['ROS_DOMAIN_ID'] == '42'
