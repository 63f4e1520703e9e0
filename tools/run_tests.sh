#!/usr/bin/env bash
# make test (after make setup, in the sourced environment): every test, plain pytest.
set -uo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
python -m pytest "$@"
rc=$?
# pytest's 5 means it collected nothing: for this project that is a failure, not a pass.
[ "$rc" -eq 5 ] && echo "test: pytest collected no tests" >&2
exit "$rc"
