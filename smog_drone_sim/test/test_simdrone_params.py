"""Every bad drone and bridge parameter is refused at construction, by its name (the nodes
then exit with one FATAL line: test_simdrone_node.py)."""
import math

import pytest

from smog_drone_sim.params import BridgeParams, DroneParams

BAD_DRONE = [
    ('time_scale', -1.0, 'time_scale must be >= 0'),
    ('time_scale', math.inf, 'time_scale must be finite'),
    ('time_scale', math.nan, 'time_scale must be finite'),
    ('speed', 0.0, 'speed must be > 0'),
    ('speed', -5.0, 'speed must be > 0'),
    ('hover_s', -1.0, 'hover_s must be >= 0'),
    ('sensor_noise_std', -0.1, 'sensor_noise_std must be >= 0'),
    ('seed', -1, 'seed must be >= 0'),
    ('switch_episode', -1, 'switch_episode must be >= 0'),
    ('altitude_m', math.nan, 'altitude_m must be finite'),
    ('altitude_m', -2.0, 'altitude_m must be >= 0'),
    ('status_period_s', 0.0, 'status_period_s must be > 0'),
    ('status_period_s', math.inf, 'status_period_s must be finite'),
    ('resend_s', -1.0, 'resend_s must be >= 0'),
    ('resend_s', math.inf, 'resend_s must be finite'),
]

BAD_BRIDGE = [
    ('baud', 0, 'baud must be > 0'),
    ('altitude_m', 0.0, 'altitude_m must be > 0'),
    ('speed_m_s', -1.0, 'speed_m_s must be > 0'),
    ('arrival_radius_m', 0.0, 'arrival_radius_m must be > 0'),
    ('heartbeat_timeout_s', math.inf, 'heartbeat_timeout_s must be finite'),
    ('on_link_return', 'hover', 'on_link_return must be resume or land'),
    ('map_origin', (1.0, 2.0), r'map_origin must be \[lat, lon, alt\]'),
    ('map_origin', (-95.0, 149.0, 584.0), 'map_origin needs latitude'),
    ('map_origin', (-35.0, math.nan, 584.0), 'map_origin must be finite'),
    ('source_system', 0, 'source_system must be a MAVLink system id'),
    ('source_system', 256, 'source_system must be a MAVLink system id'),
    ('sensor_noise_std', math.nan, 'sensor_noise_std must be finite'),
    ('seed', -3, 'seed must be >= 0'),
    ('status_period_s', -0.5, 'status_period_s must be > 0'),
    ('resend_s', -0.5, 'resend_s must be >= 0'),
    ('max_sample_age_s', 0.0, 'max_sample_age_s must be > 0'),
    ('connection', 'bogus:url', "unknown scheme 'bogus'"),
    ('connection', 'tcp:localhost', 'expected tcp:HOST:PORT'),
    ('connection', 'udpin:0.0.0.0:99999', 'expected udpin:HOST:PORT'),
]


@pytest.mark.parametrize('cls, name, value, match',
                         [(DroneParams, *b) for b in BAD_DRONE]
                         + [(BridgeParams, *b) for b in BAD_BRIDGE])
def test_bad_parameters_are_refused_by_name(cls, name, value, match):
    with pytest.raises(ValueError, match=match):
        cls(**{name: value})


@pytest.mark.parametrize('connection', ['tcp:127.0.0.1:5770', 'udpin:0.0.0.0:14550',
                                        'udp::14550', '/dev/ttyUSB0', 'COM3',
                                        '/dev/serial/by-path/pci-0000:00:14.0-usb-0:1:1.0'])
def test_good_connections_are_taken(connection):
    assert BridgeParams(connection=connection).connection == connection


def test_the_defaults_and_their_edges_are_good():
    DroneParams()
    DroneParams(time_scale=0.0, hover_s=0.0, resend_s=0.0, altitude_m=0.0)
    BridgeParams()
    BridgeParams(map_origin=(-35.36, 149.16, 584.0), source_system=1, resend_s=0.0)
