"""The benchmark scripts run (their --quick, CI-sized configuration) and print their tables.

Speed is judged from the tables they print, never asserted here: timings on a shared
machine would make a flaky test. What is asserted is that each measures what it says.
"""
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize('script, expect, writes', [
    ('smog_assimilator/benchmarks/bench_blue.py', 'faster than sklearn', ()),
    ('smog_planner/benchmarks/bench_train.py', 'updates/s', ()),
    ('smog_planner/benchmarks/bench_plan.py', 'rollout_variance at its defaults', ()),
    ('smog_bringup/benchmarks/bench_ros.py', 'slots/s', ()),
    ('smog_bringup/benchmarks/bench_online.py', 'online training: ', ()),
    ('smog_bringup/benchmarks/bench_scale.py', 'ROS slots/s', ()),
    ('smog_bringup/benchmarks/online_band.py', 'inside the in-process min..max',
     ('band.csv', 'band.md', 'band.png')),
    ('smog_planner/benchmarks/adapt_plume.py', '| frozen |',
     ('adapt.csv', 'adapt.md', 'adapt.png')),
])
def test_quick_benchmark_runs(script, expect, writes, tmp_path):
    out = ['--out', str(tmp_path)] if writes else []
    r = subprocess.run([sys.executable, str(ROOT / script), '--quick', *out],
                       capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert expect in r.stdout and 'quick' in r.stdout.lower()
    assert all((tmp_path / name).stat().st_size > 0 for name in writes)
