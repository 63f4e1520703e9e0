"""Names of the mission topics (their QoS: qos.py; their frames and units: smog_msgs)."""
GLOBAL_STATE = '/smog/global_state'
REWARDS = '/smog/rewards'
EPISODE_START = '/smog/episode_start'
ANALYSIS = '/smog/analysis'
VARIANCE = '/smog/variance'
BACKGROUND = '/smog/background'
# Per drone, relative to its namespace /drone_<i>:
WAYPOINT = 'waypoint'
OBSERVATION = 'observation'
DRONE_STATUS = 'status'
LEARNER = 'learner'  # LearnerStatus of an online-training policy node
