"""Every test session's isolation, set at import so that the nodes and missions the tests
start inherit it: localhost-only discovery and a ROS domain of its own. And the real packages
imported before collection: pytest's importlib mode would otherwise make stand-in namespace
packages of the folders of the same name (smog_drone_sim/ ...).

Run alone, the domain depends on the pid, so that test sessions side by side never meet.
Under pytest-xdist (`-n 2`, as `make test` runs), worker gwN takes domain 1 + N: below the
5-101 that a demo picks for itself (runner.isolate_ros_graph), so no mission of one worker
meets another's; a test module stays on one worker (its module fixtures and missions run
once) and the SITL tests share one (their TCP ports).
"""
import os

import pytest

import smog_assimilator  # noqa: F401
import smog_bringup  # noqa: F401
import smog_common  # noqa: F401
import smog_drone_sim  # noqa: F401
import smog_planner  # noqa: F401

_WORKER = os.environ.get('PYTEST_XDIST_WORKER', '')   # gw0, gw1, ...
os.environ.setdefault('ROS_DOMAIN_ID', str(1 + int(_WORKER[2:]) if _WORKER
                                           else 1 + os.getpid() % 100))
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

# Modules that fly ArduPilot SITL instances: one worker runs them, one after another.
SITL_MODULES = ('test_mavlink_vehicle.py', 'test_bridge_sitl.py', 'test_sitl_mission.py',
                'test_demo.py')


def pytest_collection_modifyitems(items):
    for item in items:
        module = item.nodeid.split('::')[0]
        group = 'sitl' if module.endswith(SITL_MODULES) else module
        item.add_marker(pytest.mark.xdist_group(group))
