"""The drone and mavlink_bridge nodes' parameters (declared from here; see smog_common.params),
each refused at start with its name when out of range."""
from __future__ import annotations

from dataclasses import dataclass

from smog_common.mission import GRID_DOCS, MissionConfig, mission_grid
from smog_common.params import param, require
from smog_common.secure import KEYSTORE_DOC, SECURITY_DOC

_M = MissionConfig()
# pymavlink's URL schemes (mavutil.mavlink_connection): those with a HOST:PORT, and the rest.
_NET_SCHEMES = ('tcp', 'tcpin', 'udp', 'udpin', 'udpout', 'udpbcast')
_OTHER_SCHEMES = ('mcast', 'uds', 'unix', 'ws', 'wss', 'wsserver', 'csv')
RESEND_DOC = ('s between re-sends of the latest observation until a newer waypoint is flown '
              '(at-least-once delivery); 0 = never re-send')


def _check_connection(url: str) -> None:
    """A malformed URL is refused at start, not on the vehicle's I/O thread; a device path
    (serial, log file) is taken as it is: a USB adapter may appear later."""
    scheme, sep, rest = url.partition(':')
    if not sep or url.startswith(('/', '.')):
        return
    if scheme in _NET_SCHEMES:
        port = rest.rpartition(':')[2]
        if port.isdigit() and 0 < int(port) < 65536:
            return
        raise ValueError(f'connection {url!r}: expected {scheme}:HOST:PORT')
    if scheme not in _OTHER_SCHEMES:
        raise ValueError(f'connection {url!r}: unknown scheme {scheme!r} (use one of '
                         f'{", ".join(_NET_SCHEMES + _OTHER_SCHEMES)}, or a device path)')


@dataclass(frozen=True)
class DroneParams:
    drone_id: str = param('', '"" = the last namespace component, e.g. drone_0')
    scenario: str = param('', 'the truth field it senses: "" = FFT07 trial-28 surrogate, '
                          'fft07:wind_from=DEG, plume:train|heldout:K, or a field file (CSV '
                          'x_m,y_m,ppm or .npz)')
    next_scenario: str = param('', 'a changed plume: the field it senses from episode '
                               'switch_episode on ("" = none)')
    switch_episode: int = param(0, 'the first episode of next_scenario')
    grid_width: int = param(_M.grid_width, GRID_DOCS['grid_width'])
    grid_height: int = param(_M.grid_height, GRID_DOCS['grid_height'])
    resolution: float = param(_M.resolution, GRID_DOCS['resolution'])
    speed: float = param(_M.speed, 'm/s, constant flight speed V')
    hover_s: float = param(_M.hover, 's hovering to sense after each move')
    time_scale: float = param(0.0, '0 = as fast as possible, 1 = real time, 0.1 = ten times '
                              'faster')
    sensor_noise_std: float = param(_M.sensor_noise, 'ppm (the paper: negligible); BLUE\'s v0 '
                                    'should be its square')
    seed: int = param(_M.seed, 'the mission seed: drone i draws noise stream i of it')
    altitude_m: float = param(2.0, 'sensing height reported in positions (FFT07 detectors: 2 m)')
    status_period_s: float = param(0.5, 'heartbeat period on <ns>/status')
    resend_s: float = param(1.0, RESEND_DOC)
    security: bool = param(True, SECURITY_DOC)
    keystore: str = param('', KEYSTORE_DOC)

    def __post_init__(self):
        require(self, at_least_0=('switch_episode', 'hover_s', 'time_scale', 'sensor_noise_std',
                                   'seed', 'altitude_m', 'resend_s'),
                 above_0=('speed', 'status_period_s'))
        mission_grid(self)


@dataclass(frozen=True)
class BridgeParams:
    """The MAVLink bridge node's parameters: one ArduPilot vehicle as /drone_<i>."""

    drone_id: str = param('', '"" = the last namespace component, e.g. drone_0')
    connection: str = param('tcp:127.0.0.1:5760', 'pymavlink URL: SITL instance i is '
                            'tcp:127.0.0.1:<5760+10i>; udpin:0.0.0.0:14550; /dev/ttyUSB0')
    baud: int = param(57600, 'serial links only')
    altitude_m: float = param(10.0, 'flight and sensing altitude above home (give each drone '
                              'its own to separate them)')
    speed_m_s: float = param(_M.speed, 'horizontal speed (MAV_CMD_DO_CHANGE_SPEED)')
    arrival_radius_m: float = param(2.0, 'arrived when the reported position is this close '
                                    'to the target (and slower than 1 m/s)')
    heartbeat_timeout_s: float = param(3.0, 'no vehicle HEARTBEAT for this long: link lost')
    on_link_return: str = param('resume', 'resume (fly on) or land, when the link comes back')
    map_origin: tuple = param((0.0,), 'the map\'s SW corner (lat, lon, alt AMSL), shared by '
                              'every drone of the map; [0.0] = the home is the centre of cell 0')
    signing_key: str = param('', 'MAVLink 2 signing key (64 hex digits or a passphrase); '
                             '"" = unsigned')
    install_signing_key: bool = param(False, 'send the key to the vehicle (SETUP_SIGNING) '
                                      'first: only over a trusted link')
    source_system: int = param(245, 'the bridge\'s MAVLink system id')
    scenario: str = param('', 'the field the default sensor samples: "" = FFT07 surrogate, '
                          'fft07:wind_from=DEG, plume:train|heldout:K, or a field file '
                          '(on the mission\'s grid)')
    grid_width: int = param(_M.grid_width, GRID_DOCS['grid_width'])
    grid_height: int = param(_M.grid_height, GRID_DOCS['grid_height'])
    resolution: float = param(_M.resolution, GRID_DOCS['resolution'])
    sensor: str = param('field', 'sensor source: field (the scenario at the reported '
                        'position), or a plugin of entry-point group smog.sensors')
    sensor_noise_std: float = param(_M.sensor_noise, 'ppm, noise of the field sensor')
    seed: int = param(_M.seed, 'the mission seed: drone i draws noise stream i of it')
    status_period_s: float = param(0.5, 'DroneStatus period on <ns>/status')
    resend_s: float = param(1.0, RESEND_DOC)
    security: bool = param(True, SECURITY_DOC)
    keystore: str = param('', KEYSTORE_DOC)
    max_sample_age_s: float = param(1.0, 's: an arrival seen later than this (or while the '
                                    'link is down) is not sensed; the vehicle is sent to the '
                                    'cell again for a fresh position')

    def __post_init__(self):
        require(self, at_least_0=('sensor_noise_std', 'seed', 'resend_s'),
                 above_0=('baud', 'altitude_m', 'speed_m_s', 'arrival_radius_m',
                          'heartbeat_timeout_s', 'status_period_s', 'max_sample_age_s'))
        mission_grid(self)
        if not 1 <= self.source_system <= 255:
            raise ValueError(f'source_system must be a MAVLink system id 1..255, got '
                             f'{self.source_system!r}')
        if self.on_link_return not in ('resume', 'land'):
            raise ValueError(f'on_link_return must be resume or land, got '
                             f'{self.on_link_return!r}')
        if len(self.map_origin) not in (1, 3):
            raise ValueError(f'map_origin must be [lat, lon, alt] or [0.0], got '
                             f'{list(self.map_origin)}')
        if len(self.map_origin) == 3 and not (abs(self.map_origin[0]) <= 90
                                              and abs(self.map_origin[1]) <= 180):
            raise ValueError(f'map_origin needs latitude in [-90, 90] and longitude in '
                             f'[-180, 180] degrees, got {list(self.map_origin)}')
        _check_connection(self.connection)

    def origin(self) -> tuple | None:
        return tuple(float(v) for v in self.map_origin) if len(self.map_origin) == 3 else None
