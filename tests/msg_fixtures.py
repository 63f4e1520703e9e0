"""One fully populated instance of every smog_msgs message, and a message-to-dict converter."""
import array
import math

import numpy as np
from geometry_msgs.msg import Point
from std_msgs.msg import Header

from smog_msgs.msg import (
    Auth,
    DroneStatus,
    EpisodeStart,
    GlobalState,
    LearnerStatus,
    Observation,
    PollutionMap,
    RewardSplit,
    Waypoint,
)


def _header(sec):
    h = Header(frame_id='map')
    h.stamp.sec, h.stamp.nanosec = sec, 123456789
    return h


def _auth(signer, seq):
    return Auth(signer=signer, mission='a1b2', seq=2 ** 62 + seq, signature=bytes(range(64)))


def _map(width, height, quantity, unit, seed):
    values = np.random.default_rng(seed).uniform(0.0, 300.0, width * height).astype(np.float32)
    m = PollutionMap(header=_header(7), auth=_auth('/assimilator', seed), width=width,
                     height=height, resolution=50.0,
                     origin=Point(x=-12.5, y=3.25, z=2.0), quantity=quantity, unit=unit)
    m.data = array.array('f', values.tobytes())
    return m


def build_messages():
    """topic name -> message; every field differs from its default."""
    ids = ['drone_0', 'drone_1', 'drone_2']
    return {
        'pollution_map': _map(100, 100, 'concentration', 'ppm', 1),  # 10,000 cells
        'observation': Observation(
            header=_header(11), auth=_auth('/drone_2/drone', 1), drone_id='drone_2', episode=4,
            step=17,
            position=Point(x=275.0, y=425.0, z=2.0), cell=85, ppm=143.625,
            budget_remaining=1234.5, landed=True),
        'waypoint': Waypoint(header=_header(12), auth=_auth('/drone_1/policy', 2),
                             drone_id='drone_1', episode=4, step=18,
                             cell=99, land=True),
        'global_state': GlobalState(
            header=_header(13), auth=_auth('/assimilator', 3), episode=4, step=18,
            drone_ids=ids,
            positions=[Point(x=25.0, y=25.0, z=2.0), Point(x=475.0, y=25.0, z=2.5),
                       Point(x=25.0, y=475.0, z=3.0)],
            budgets=[2000.0, 1500.25, 0.0], active=[True, True, False],
            lost=[False, True, True],
            analysis=_map(10, 10, 'concentration', 'ppm', 2),
            variance=_map(10, 10, 'variance', 'ppm^2', 3), done=True),
        'reward_split': RewardSplit(header=_header(14), auth=_auth('/assimilator', 4),
                                    episode=4, step=18, scheme='difference',
                                    team_reward=-0.75, drone_ids=ids,
                                    rewards=[-0.5, -0.25, 0.0]),
        'episode_start': EpisodeStart(header=_header(15), auth=_auth('/assimilator', 5),
                                      episode=5, drone_ids=ids,
                                      start_cells=[0, 45, 99], budgets=[2000.0, 3000.0, 4000.0],
                                      evaluation=True),
        'learner_status': LearnerStatus(
            header=_header(17), drone_id='drone_2', episode=6, step=11, env_step=2 ** 40 + 3,
            train_step=12345, epsilon=0.1, loss=2.5, last_return=-0.125,
            checkpoint='runs/online/drone_2/step_000002000'),
        'drone_status': DroneStatus(
            header=_header(16), auth=_auth('/drone_0/drone', 6), drone_id='drone_0',
            link_state=DroneStatus.LINK_DEGRADED,
            seconds_since_heartbeat=1.5, flight_mode='GUIDED', armed=True,
            battery_voltage=15.25, battery_remaining=0.5, position=Point(x=1.0, y=2.0, z=30.0)),
    }


def to_dict(msg):
    """A message as nested plain Python values (floats kept exact, NaN as the string 'nan')."""
    if hasattr(msg, 'get_fields_and_field_types'):
        return {name: to_dict(getattr(msg, name)) for name in msg.get_fields_and_field_types()}
    if isinstance(msg, (list, tuple, array.array, np.ndarray)):
        return [to_dict(v) for v in msg]
    if isinstance(msg, (float, np.floating)):
        return 'nan' if math.isnan(msg) else float(msg)
    if isinstance(msg, np.integer):
        return int(msg)
    if isinstance(msg, np.bool_):
        return bool(msg)
    return msg
