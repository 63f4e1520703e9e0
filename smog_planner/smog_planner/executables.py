"""The package's executables (setup.py's console_scripts): see smog_common.entry."""
from smog_common.entry import node

policy = node('smog_planner.policy_node')
