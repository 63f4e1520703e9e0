"""Fixtures of the launch runner's tests (test_launcher, test_runner): tiny Python executables
in a fake ament prefix under tmp_path, and launch files written there."""
import sys
import textwrap
import time

import pytest

# The tiny executables. 'talker' says ready, then waits for SIGINT and exits 0 on it.
SCRIPTS = {
    'talker': """
        import signal, sys, time
        def stop(signum, frame):
            print('got SIGINT'); sys.exit(0)
        signal.signal(signal.SIGINT, stop)
        print('ready')
        print('to stderr', file=sys.stderr)
        while True:
            time.sleep(0.05)
    """,
    'crasher': """
        import sys, time
        time.sleep(0.5)  # the others are up by then
        print('crashing')
        sys.exit(3)
    """,
    'finisher': """
        print('done')
    """,
    'slow_finisher': """
        import time
        time.sleep(0.5)
        print('done')
    """,
    'fatal': """
        import sys, time
        time.sleep(0.5)  # the others are up by then
        print('[FATAL] [FakeNode]: time_scale must be >= 0, got -1.0', file=sys.stderr)
        sys.exit(1)
    """,
    'crash_once': """
        import os, sys
        if not os.path.exists(os.environ['SMOG_MARK']):
            open(os.environ['SMOG_MARK'], 'w').close()
            print('crashing')
            sys.exit(3)
        print('done')
    """,
    'stubborn': """
        import signal, time
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        print('ready')
        while True:
            time.sleep(0.05)
    """,
}


@pytest.fixture
def prefix(tmp_path, monkeypatch):
    """A fake ament prefix with packages fakepkg (the scripts) and otherpkg; AMENT_PREFIX_PATH
    points at it."""
    root = tmp_path / 'install'
    for pkg in ('fakepkg', 'otherpkg'):
        marker = root / 'share' / 'ament_index' / 'resource_index' / 'packages' / pkg
        marker.parent.mkdir(parents=True, exist_ok=True)
        marker.write_text('')
        (root / 'share' / pkg / 'config').mkdir(parents=True)
        (root / 'lib' / pkg).mkdir(parents=True)
    (root / 'share' / 'fakepkg' / 'config' / 'params.yaml').write_text(
        '/**:\n  ros__parameters: {}\n')
    for name, body in SCRIPTS.items():
        exe = root / 'lib' / 'fakepkg' / name
        exe.write_text(f'#!{sys.executable} -u\n' + textwrap.dedent(body))
        exe.chmod(0o755)
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(root))
    return root


@pytest.fixture
def launch_file(tmp_path):
    def write(body, name='test.launch.yaml'):
        path = tmp_path / name
        path.write_text(textwrap.dedent(body))
        return str(path)
    return write


@pytest.fixture
def gone():
    """gone(pid, within_s): whether the process ends within that time (a zombie waiting for
    whoever reaps orphans counts as gone)."""
    def ended(pid, within_s=5.0):
        deadline = time.monotonic() + within_s
        while time.monotonic() < deadline:
            try:
                with open(f'/proc/{pid}/stat') as stat:
                    if stat.read().rsplit(')', 1)[1].split()[0] == 'Z':
                        return True
            except FileNotFoundError:
                return True
            time.sleep(0.02)
        return False
    return ended
