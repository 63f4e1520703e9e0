#!/usr/bin/env bash
# make test (after make setup, in the sourced environment): the linter, then every test.
set -uo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
echo "test: ruff check (ruff.toml)"
ruff check . || { echo "test: the linter failed (ruff check . --fix mends the [*] ones)" >&2; exit 1; }
# Two workers (pytest-xdist), each its own ROS domain (conftest.py); tests that start SITL
# instances share one (xdist_group 'sitl').
python -m pytest -n 2 --dist loadgroup "$@"
rc=$?
# pytest's 5 means it collected nothing: for this project that is a failure, not a pass.
[ "$rc" -eq 5 ] && echo "test: pytest collected no tests" >&2
exit "$rc"
