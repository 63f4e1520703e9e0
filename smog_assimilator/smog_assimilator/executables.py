"""The package's executables (setup.py's console_scripts): see smog_common.entry."""
from smog_common.entry import node

assimilator = node('smog_assimilator.assimilator_node')
