"""The package's node executables (setup.py's console_scripts): see smog_common.entry."""
from smog_common.entry import node

drone = node('smog_drone_sim.drone_node')
mavlink_bridge = node('smog_drone_sim.mavlink_bridge_node')
