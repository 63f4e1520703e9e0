#!/usr/bin/env bash
# make setup: the venv with every pinned dependency, the two wheel defects mended, the
# colcon workspace built. Idempotent: each stage is skipped while its inputs are unchanged.
# Any failure ends with one line "setup: <reason>" on stderr and a non-zero exit.
set -uo pipefail

ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
VENV="$ROOT/.venv"
WS="$ROOT/ros2_ws"
PYTHON=${PYTHON:-python3.11}
LOG="$ROOT/.venv-setup.log"

die() { echo "setup: $*" >&2; exit 1; }
say() { echo "setup: $*"; }
sha() { sha256sum | cut -c1-64; }

# --- preconditions -----------------------------------------------------------------------
command -v "$PYTHON" >/dev/null 2>&1 ||
  die "$PYTHON not found: smog needs Python 3.11 (set PYTHON=/path/to/python3.11)"
ver=$("$PYTHON" -c 'import sys; print("%d.%d" % sys.version_info[:2])' 2>/dev/null) ||
  die "$PYTHON does not run"
[ "$ver" = "3.11" ] || die "$PYTHON is Python $ver; smog needs Python 3.11 (set PYTHON=...)"
"$PYTHON" -c 'import venv, ensurepip' 2>/dev/null ||
  die "$PYTHON lacks venv/ensurepip (Debian: apt-get install python3.11-venv)"
command -v cmake >/dev/null 2>&1 || die "cmake not found (apt-get install cmake)"
command -v c++ >/dev/null 2>&1 || die "no C++ compiler found (apt-get install g++)"

# --- venv + pinned dependencies -----------------------------------------------------------
lock_sum=$(cat "$ROOT/requirements.lock" | sha)
if [ ! -x "$VENV/bin/python" ] || [ "$(cat "$VENV/.smog-lock" 2>/dev/null)" != "$lock_sum" ]; then
  free_kb=$(df -Pk "$ROOT" | awk 'NR==2 {print $4}')
  [ "${free_kb:-0}" -ge 3000000 ] ||
    die "only $((free_kb / 1024)) MiB free on $(df -P "$ROOT" | awk 'NR==2 {print $6}'); the venv needs about 3 GiB"
  if [ ! -x "$VENV/bin/python" ]; then
    say "creating $VENV with $PYTHON"
    "$PYTHON" -m venv "$VENV" >"$LOG" 2>&1 || die "could not create the venv (see $LOG)"
  fi
  say "installing the pinned dependencies (requirements.lock; about a minute, log in $LOG)"
  if ! "$VENV/bin/python" -m pip install --disable-pip-version-check --no-input \
      --progress-bar off -r "$ROOT/requirements.lock" >>"$LOG" 2>&1; then
    reason=$(grep -E "^ERROR|error:" "$LOG" | tail -n 1)
    die "pip could not install the pinned dependencies: ${reason:-see $LOG}"
  fi
  rm -f "$VENV/.smog-mended"
  echo "$lock_sum" >"$VENV/.smog-lock"
fi

# --- mend the wheels ----------------------------------------------------------------------
# Defect 2 of the notes: exported CMake targets name the build machine's Python and numpy
# include dirs; rewrite them to this interpreter's. (Defect 1, the re-exec of the
# bootstrapper .pth, is avoided by setup.bash exporting the library path and the guard.)
if [ ! -f "$VENV/.smog-mended" ]; then
  "$VENV/bin/python" "$ROOT/tools/mend_wheels.py" "$VENV" || die "mending the ROS wheels failed"
  touch "$VENV/.smog-mended"
fi

# --- build the workspace -------------------------------------------------------------------
# shellcheck source=../setup.bash
SMOG_SETUP_QUIET=1 source "$ROOT/setup.bash" --no-overlay
# Python sources are symlink-installed, so only build inputs trigger a rebuild.
src_sum=$(cd "$ROOT" && find smog_msgs smog_common smog_drone_sim smog_assimilator smog_planner smog_bringup \
  \( -name __pycache__ -o -name '*.egg-info' \) -prune -o -type f \
  \( -name package.xml -o -name setup.py -o -name setup.cfg -o -name CMakeLists.txt \
     -o -name '*.msg' -o -path '*/config/*' -o -path '*/launch/*' -o -path '*/resource/*' \) \
  -print | LC_ALL=C sort | xargs sha256sum | sha)
if [ ! -f "$WS/install/setup.bash" ] || [ "$(cat "$WS/install/.smog-src" 2>/dev/null)" != "$src_sum" ]; then
  say "building the colcon workspace in ros2_ws (log in ros2_ws/log)"
  if ! (cd "$WS" && colcon build --symlink-install --event-handlers console_cohesion- \
        --cmake-args -DPython3_EXECUTABLE="$VENV/bin/python" -DBUILD_TESTING=OFF \
        >"$WS/colcon-build.log" 2>&1); then
    reason=$(grep -E "Failed|Error|error" "$WS/colcon-build.log" | head -n 1)
    die "colcon build failed: ${reason:-see ros2_ws/colcon-build.log}"
  fi
  echo "$src_sum" >"$WS/install/.smog-src"
fi
say "ready: 'source setup.bash' gives the venv and the workspace overlay"
