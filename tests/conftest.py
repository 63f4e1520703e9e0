"""Isolation for tests that start ROS 2 processes: own domain id, localhost-only discovery."""
import os

# Set at import, before any test starts a node, so child processes inherit them. The
# domain id depends on the pid so that parallel test sessions on one machine never meet.
os.environ.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 100))
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
