# Source this file (bash) for a shell with smog's venv and ROS 2 workspace overlay:
#   source setup.bash
# It does what the ros-wheels-bootstrapper .pth would otherwise do by re-executing every
# Python start: put the wheels' bundled libraries on LD_LIBRARY_PATH, once, here.
_smog_root=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
_smog_venv="$_smog_root/.venv"
if [ ! -x "$_smog_venv/bin/python" ]; then
  echo "setup.bash: no venv at $_smog_venv; run 'make setup' first" >&2
  unset _smog_root _smog_venv
  return 1 2>/dev/null || exit 1
fi
export VIRTUAL_ENV="$_smog_venv"
case ":$PATH:" in *":$_smog_venv/bin:"*) ;; *) export PATH="$_smog_venv/bin:$PATH" ;; esac
_smog_libs="$_smog_venv/lib"
for _d in "$_smog_venv"/lib/python3.11/site-packages/ros_*.libs; do
  [ -d "$_d" ] && _smog_libs="$_smog_libs:$_d"
done
case ":${LD_LIBRARY_PATH:-}:" in
  *":$_smog_venv/lib:"*) ;;
  *) export LD_LIBRARY_PATH="$_smog_libs${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}" ;;
esac
export _ROS_WHEELS_BOOTSTRAP_COMPLETE=1
export AMENT_PREFIX_PATH="$_smog_venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export CMAKE_PREFIX_PATH="$_smog_venv${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}"
export RMW_IMPLEMENTATION=${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}
export ROS_DISTRO=jazzy ROS_VERSION=2 ROS_PYTHON_VERSION=3
# Small matrices dominate smog's science: one BLAS thread unless the user says otherwise.
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1} OPENBLAS_NUM_THREADS=${OPENBLAS_NUM_THREADS:-1} MKL_NUM_THREADS=${MKL_NUM_THREADS:-1}
if [ "${1:-}" != "--no-overlay" ]; then
  if [ -f "$_smog_root/ros2_ws/install/setup.bash" ]; then
    # shellcheck disable=SC1091
    source "$_smog_root/ros2_ws/install/setup.bash"
  else
    echo "setup.bash: workspace not built; run 'make setup'" >&2
  fi
fi
unset _smog_root _smog_venv _smog_libs _d
