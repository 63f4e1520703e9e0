"""make setup's environment: the README's import line, and one-line reasons for bad set-ups."""
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _bash(script, **env):
    return subprocess.run(['bash', '-c', script], cwd=ROOT, capture_output=True, text=True,
                          timeout=120, env={**os.environ, **env})


def test_sourced_shell_imports_rclpy_and_messages_without_reexec():
    r = _bash('source setup.bash && python -c "import os, rclpy, smog_msgs.msg;'
              " print(os.environ['_ROS_WHEELS_BOOTSTRAP_COMPLETE'],"
              ' smog_msgs.msg.Waypoint().land)"')
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ['1', 'False']


def test_missing_python_is_one_line_reason():
    r = _bash('bash tools/setup.sh', PYTHON='/nonexistent/python3.11')
    assert r.returncode != 0
    assert r.stderr.strip().splitlines() == [
        'setup: /nonexistent/python3.11 not found: smog needs Python 3.11 '
        '(set PYTHON=/path/to/python3.11)']


def test_wrong_python_version_is_one_line_reason(tmp_path):
    fake = tmp_path / 'python3.11'
    fake.write_text('#!/bin/sh\necho 3.10\n')
    fake.chmod(0o755)
    r = _bash('bash tools/setup.sh', PYTHON=str(fake))
    assert r.returncode != 0
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('setup: ') and 'Python 3.10' in lines[0]


def test_failed_install_is_one_line_reason(tmp_path):
    # A copy of the set-up against an empty venv and a lock naming a package no index has.
    root = tmp_path / 'repo'
    (root / 'tools').mkdir(parents=True)
    for f in ('tools/setup.sh', 'tools/mend_wheels.py', 'setup.bash'):
        (root / f).write_text((ROOT / f).read_text())
    (root / 'requirements.lock').write_text('smog-no-such-package-anywhere==0.0.1\n')
    r = subprocess.run(['bash', str(root / 'tools/setup.sh')], capture_output=True, text=True,
                       timeout=300, env={**os.environ, 'PIP_NO_INDEX': '1'})
    assert r.returncode != 0
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith('setup: pip could not install the pinned dependencies')
    assert 'smog-no-such-package-anywhere' in lines[0]


def test_xdist_groups_keep_their_tests_on_one_worker(tmp_path):
    """make test's --dist loadgroup: the SITL tests and each fault-table configuration rely on
    it (pytest-xdist 3.8 under pytest 9.2 spread a group over the workers, silently)."""
    (tmp_path / 'test_grouped.py').write_text(
        'import os\nimport pytest\n\n\n'
        "@pytest.mark.parametrize('i', [pytest.param(i, marks=pytest.mark.xdist_group('g'))\n"
        '                               for i in range(6)])\n'
        'def test_one(i):\n'
        "    with open(os.path.join(os.path.dirname(__file__), 'workers'), 'a') as f:\n"
        "        f.write(os.environ['PYTEST_XDIST_WORKER'] + '\\n')\n")
    r = subprocess.run([sys.executable, '-m', 'pytest', '-n', '2', '--dist', 'loadgroup',
                        '-p', 'no:cacheprovider', '-q', str(tmp_path)],
                       cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout[-2000:]
    workers = (tmp_path / 'workers').read_text().split()
    assert len(workers) == 6 and len(set(workers)) == 1, workers
