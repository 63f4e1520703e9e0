#!/usr/bin/env bash
# make test (after make setup, in the sourced environment): the linter, then every test.
set -uo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
echo "test: ruff check (ruff.toml)"
ruff check . || { echo "test: the linter failed (ruff check . --fix mends the [*] ones)" >&2; exit 1; }
# Three workers (pytest-xdist) on two cores: a third of the suite's time is waiting (SITL in
# real time, pauses, timeouts), which a third worker fills. Each has its own ROS domain
# (conftest.py); tests that start SITL instances share one (xdist_group 'sitl'), and so do
# each fault-table configuration's cases (tests/test_faults.py).
# The workers oversubscribe the cores by design, so where torch is given two threads (the
# training benchmark, the paper preset) its OpenMP threads wait asleep: spinning, one holds
# the core its partner needs (measured beside busy processes: a 2-thread C51 update at 1.5
# updates/s, 80 with this; alone, though, 66 against 92, so it is not the product's default).
export OMP_WAIT_POLICY=${OMP_WAIT_POLICY:-PASSIVE}
# The slowest tests are listed at the end: where the run's time goes, in every CI log.
python -m pytest -n "${SMOG_TEST_WORKERS:-3}" --dist loadgroup --durations=25 "$@"
rc=$?
# pytest's 5 means it collected nothing: for this project that is a failure, not a pass.
[ "$rc" -eq 5 ] && echo "test: pytest collected no tests" >&2
exit "$rc"
