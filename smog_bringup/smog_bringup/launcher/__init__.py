"""Run a ROS 2 YAML launch file the way ``ros2 launch`` would, without the launch packages.

ROS 2 comes from PyPI wheels here and ``launch``, ``launch_ros`` and ``ros2cli`` are not
installable, so this package reads the standard launch_yaml schema of ROS 2 Jazzy (launch 3.4,
launch_ros 0.26) and starts the same executables with the same command lines that
launch_ros builds. A mission is therefore described once: the same file works with
``ros2 launch`` on a full install and with this runner here.

Only what smog's launch files use is supported; every other construct is refused with the
file and line, never ignored. Attribute types are checked as launch_yaml checks them, so a
file accepted here is also accepted by ``ros2 launch``.

Supported: actions ``arg`` (default, description, choice), ``let``, ``group`` (scoped),
``push-ros-namespace``/``push_ros_namespace``, ``set_env``, ``unset_env``, ``node`` and
``executable``; ``if``/``unless`` on every action; substitutions ``$(var)``, ``$(env)``,
``$(eval)``, ``$(find-pkg-share)``, ``$(find-pkg-prefix)``, ``$(dirname)``.

Modules: frontend (YAML, entities, the substitution grammar, errors with lines),
substitutions (evaluation, the ament index), actions and parameters (node params),
description (the parsed file), supervision (running the processes). Pure Python (PyYAML
only, no rclpy), so it is cheap to import and to test.
"""
from .actions import ProcessSpec
from .description import LaunchArgument, LaunchDescription, format_specs
from .frontend import LaunchError
from .substitutions import find_package_prefix, find_package_share
from .supervision import run

__all__ = ['LaunchError', 'LaunchArgument', 'ProcessSpec', 'LaunchDescription', 'run',
           'format_specs', 'find_package_prefix', 'find_package_share']
