"""A node executable stopped while it still imports its modules ends quietly (exit 0, no
traceback), as a launch stopped early stops it."""
import os
import signal
import subprocess
import sys
import textwrap
import time


def test_sigint_while_a_node_module_imports_ends_quietly(tmp_path):
    loading = tmp_path / 'loading'
    (tmp_path / 'slow_node.py').write_text(textwrap.dedent(f"""
        import pathlib, time
        pathlib.Path({str(loading)!r}).touch()
        time.sleep(60)  # an import that takes its time (torch on a loaded machine)
        def main(args=None):
            raise AssertionError('not reached')
    """))
    env = {**os.environ, 'PYTHONPATH': os.pathsep.join([str(tmp_path), *sys.path])}
    proc = subprocess.Popen(
        [sys.executable, '-c', "from smog_common.entry import node; node('slow_node')()"],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while not loading.exists():
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 0 and err == '' and out == '', (proc.returncode, err)
