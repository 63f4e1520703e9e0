"""The package's node executables (setup.py's console_scripts): see smog_common.entry."""
from smog_common.entry import node

views = node('smog_bringup.views_node')
fleet = node('smog_bringup.fleet_node')
