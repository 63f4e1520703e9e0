"""Every test session's isolation, set at import so that the nodes and missions the tests
start inherit it: localhost-only discovery and a ROS domain of its own (held: domain.py), so
that test sessions side by side never meet. And the real packages imported before collection:
pytest's importlib mode would otherwise make stand-in namespace packages of the folders of
the same name (smog_drone_sim/ ...).
"""
import os

import smog_assimilator  # noqa: F401
import smog_bringup  # noqa: F401
import smog_common  # noqa: F401
import smog_drone_sim  # noqa: F401
import smog_planner  # noqa: F401
from smog_common.domain import claim_domain

# pytest-xdist's workers (gw0, gw1, ...) inherit the controller's domain: each takes its own.
if os.environ.get('PYTEST_XDIST_WORKER') or not os.environ.get('ROS_DOMAIN_ID'):
    os.environ['ROS_DOMAIN_ID'] = str(claim_domain())
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
