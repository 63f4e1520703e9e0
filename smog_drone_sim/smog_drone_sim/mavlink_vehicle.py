"""Fly one ArduPilot Copter over MAVLink to map-frame targets: the core of mavlink_bridge.

No ROS here: the bridge node constructs a `MavlinkVehicle`, calls `start()`, `goto()`,
`goto_cell()`, `land()` and `close()`, and reads the `state` snapshot from its timers. All
calls return at once; the MAVLink I/O runs on the vehicle's own daemon thread, which is the
only user of the pymavlink connection (the node never touches it).

Behaviour, in MAVLink messages (ArduPilot Copter, as MAVROS and MAVProxy drive it):

- The bridge is MAVLink system `source_system` (245 by default; not 255, so a ground station
  keeps its usual id) and component MAV_COMP_ID_ONBOARD_COMPUTER, and sends HEARTBEAT
  (MAV_TYPE_ONBOARD_CONTROLLER) every `gcs_heartbeat_s`. ArduPilot's GCS failsafe watches
  only MAV_GCS_SYSID (SYSID_MYGCS before 4.7; 255 by default): set source_system=255 to
  make it watch the bridge.
- The vehicle is the first autopilot heard (HEARTBEAT from a component whose autopilot is
  not MAV_AUTOPILOT_INVALID), or `target_system`. On its first heartbeat the bridge asks
  for telemetry with MAV_CMD_SET_MESSAGE_INTERVAL (GLOBAL_POSITION_INT, SYS_STATUS) and for
  HOME_POSITION with MAV_CMD_REQUEST_MESSAGE, repeated until it arrives (ArduPilot ACKs the
  request but has no home until its EKF has an origin).
- Every COMMAND_LONG waits for its COMMAND_ACK: at most one command is in flight (ACKs
  name only the command id), a missing ACK is resent `command_retries` times with the
  confirmation field counting up, MAV_RESULT_IN_PROGRESS extends the wait, and a refusal is
  an error carrying the MAV_RESULT name (`state.error`, phase 'failed').
- goto(): MAV_CMD_DO_SET_MODE (GUIDED, custom mode 4), MAV_CMD_COMPONENT_ARM_DISARM, and
  MAV_CMD_NAV_TAKEOFF sent the moment the arm ACK arrives (Copter disarms an idle armed
  vehicle after ~10 s of simulated time, 1 s wall at SITL speedup 10). Refusals of the mode
  or the arming (pre-arm checks: "PreArm: Need Position Estimate", reported in STATUSTEXT)
  are retried every `arm_retry_s` until `arm_timeout_s`. Once the vehicle reports
  `takeoff_fraction` of the altitude (a target sent during the climb cuts it short), the
  bridge sends MAV_CMD_DO_CHANGE_SPEED and a position-only SET_POSITION_TARGET_GLOBAL_INT
  (MAV_FRAME_GLOBAL_RELATIVE_ALT_INT), resent every `setpoint_period_s` (setpoints get no
  ACK and may be lost) until the vehicle's own GLOBAL_POSITION_INT is within
  `arrival_radius_m` of the target, horizontally and in altitude, at a ground speed below
  `arrival_speed_m_s`. Then it hovers there (GUIDED holds the last target).
- land(): MAV_CMD_NAV_LAND; landed once the heartbeat says disarmed (Copter disarms itself
  after touchdown).
- Link: no vehicle HEARTBEAT for `heartbeat_timeout_s` -> link 'lost'; commands wait (their
  retries are not spent on a dead link). When heartbeats return, `link_policy` 'resume'
  resends the command in flight and the target; 'land' lands. `state.recovery` says which.
- Signing: with `signing_key` every message sent is MAVLink 2 signed and unsigned or
  wrongly signed messages from the vehicle are dropped. `install_signing_key` first sends
  SETUP_SIGNING to the vehicle (use it only over a trusted link, e.g. USB or SITL SERIAL0,
  which ArduPilot never requires to be signed) and accepts unsigned messages on that link.

Frames: targets and positions are in the ENU `map` frame, converted with `geo` through the
map's geodetic origin. Positions come from GLOBAL_POSITION_INT, not LOCAL_POSITION_NED,
which is relative to each vehicle's own EKF origin. All drones of one map must share
`map_origin`; by default it is the vehicle's home moved by (-resolution/2, -resolution/2),
so that home is the centre of cell 0. Global targets make each vehicle's home (EKF origin)
irrelevant to where it flies.

All times are wall-clock seconds (time.monotonic), whatever the SITL speedup.
"""
from __future__ import annotations

import collections
import hashlib
import logging
import math
import threading
import time
from dataclasses import dataclass

from pymavlink import mavutil

from .geo import Geodetic, enu_to_geodetic, geodetic_to_enu

__all__ = ['Arrival', 'MavlinkVehicle', 'VehicleConfig', 'VehicleState', 'signing_key_bytes']

M = mavutil.mavlink
COPTER_GUIDED = 4
POSITION_ONLY = (M.POSITION_TARGET_TYPEMASK_VX_IGNORE | M.POSITION_TARGET_TYPEMASK_VY_IGNORE
                 | M.POSITION_TARGET_TYPEMASK_VZ_IGNORE | M.POSITION_TARGET_TYPEMASK_AX_IGNORE
                 | M.POSITION_TARGET_TYPEMASK_AY_IGNORE | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE
                 | M.POSITION_TARGET_TYPEMASK_YAW_IGNORE
                 | M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)  # 0x0DF8
NAN = float('nan')
LINK_POLICIES = ('resume', 'land')
MAX_REPORTS = 20  # refusals / pre-arm texts kept in the state


def _name(enum: str, value: int) -> str:
    entry = M.enums[enum].get(value)
    return entry.name if entry is not None else f'{enum}({value})'


def signing_key_bytes(key) -> bytes:
    """A 32-byte MAVLink 2 secret key; a str is a passphrase hashed with SHA-256 (MAVProxy's
    `signing setup <passphrase>` convention)."""
    if isinstance(key, str):
        return hashlib.sha256(key.encode()).digest()
    key = bytes(key)
    if len(key) != 32:
        raise ValueError(f'a MAVLink signing key has 32 bytes, got {len(key)}')
    return key


@dataclass(frozen=True)
class VehicleConfig:
    """Settings of one vehicle link; times in wall seconds."""

    # pymavlink URL: SITL instance i is tcp:127.0.0.1:<5760 + 10 i>; also udpin:..., /dev/tty...
    url: str = 'tcp:127.0.0.1:5760'
    baud: int = 57600  # serial links only
    map_origin: tuple[float, float, float] | None = None  # (lat, lon, alt AMSL); None: from home
    grid_resolution_m: float = 50.0  # only for the default map origin
    altitude_m: float = 10.0  # flight altitude above home
    speed_m_s: float | None = 10.0  # horizontal speed (MAV_CMD_DO_CHANGE_SPEED); None: vehicle's
    arrival_radius_m: float = 2.0
    arrival_speed_m_s: float | None = 1.0  # None: position alone decides arrival
    takeoff_fraction: float = 0.95
    source_system: int = 245
    source_component: int = M.MAV_COMP_ID_ONBOARD_COMPUTER
    target_system: int | None = None  # None: the first autopilot heard
    telemetry_hz: float = 10.0  # GLOBAL_POSITION_INT rate (the vehicle's clock)
    gcs_heartbeat_s: float = 1.0
    heartbeat_timeout_s: float = 3.0
    link_policy: str = 'resume'
    command_timeout_s: float = 1.0  # per attempt
    command_retries: int = 2
    arm_retry_s: float = 1.0
    arm_timeout_s: float = 120.0
    takeoff_timeout_s: float = 60.0
    setpoint_period_s: float = 1.0
    home_request_s: float = 1.0
    reconnect_s: float = 1.0
    signing_key: bytes | str | None = None
    install_signing_key: bool = False

    def __post_init__(self):
        if self.link_policy not in LINK_POLICIES:
            raise ValueError(f'link_policy must be one of {LINK_POLICIES}, '
                             f'got {self.link_policy!r}')
        if self.install_signing_key and self.signing_key is None:
            raise ValueError('install_signing_key needs a signing_key')
        for name in ('altitude_m', 'arrival_radius_m', 'telemetry_hz', 'gcs_heartbeat_s',
                     'heartbeat_timeout_s', 'command_timeout_s', 'setpoint_period_s'):
            if not getattr(self, name) > 0:
                raise ValueError(f'{name} must be > 0, got {getattr(self, name)!r}')


@dataclass(frozen=True)
class Arrival:
    """The vehicle reached goal `goal` (an id from goto()) at map-frame `position`."""

    goal: int
    position: tuple[float, float, float]
    leg_m: float  # flown since the previous arrival, or since the end of the takeoff
    time: float  # time.monotonic()


@dataclass(frozen=True)
class VehicleState:
    """A consistent snapshot of the vehicle and the bridge (read with MavlinkVehicle.state).

    phase: 'connecting' (no heartbeat yet), 'idle' (on the ground), 'preflight' (mode,
    arming), 'takeoff', 'hover' (at altitude, no target reached yet), 'flying', 'arrived',
    'landing', 'landed', 'failed' (see error; a new goal tries again).
    """

    link: str  # 'never', 'ok' or 'lost'
    seconds_since_heartbeat: float  # inf before the first
    phase: str
    mode: str  # e.g. 'GUIDED', '' before the first heartbeat
    armed: bool
    battery_voltage: float  # V, NaN if unknown
    battery_remaining: float  # 0..1, NaN if unknown
    position: tuple[float, float, float]  # map frame ENU metres, NaN if unknown
    altitude_m: float  # above home, NaN if unknown
    ground_speed_m_s: float
    home: Geodetic | None
    map_origin: Geodetic | None
    goal: int  # id of the latest goal (goto/land), 0 for none
    target: tuple[float, float] | None  # map-frame target of the latest goto
    arrival: Arrival | None  # the latest arrival
    odometer_m: float  # flown while armed, from reported positions
    arm_refusals: tuple[str, ...]  # MAV_RESULT names of refused mode/arm commands
    prearm_texts: tuple[str, ...]  # STATUSTEXT 'PreArm:'/'Arm:' reasons seen
    link_losses: int
    recovery: str  # action at the last link return: '', 'resume' or 'land'
    statustext: str  # the latest STATUSTEXT
    error: str  # '' unless phase is 'failed'


@dataclass(frozen=True)
class _Goal:
    id: int
    kind: str  # 'goto' or 'land'
    east: float = NAN
    north: float = NAN


class _Command:
    __slots__ = ('command', 'params', 'on_result', 'attempts', 'sent_at')

    def __init__(self, command, params, on_result):
        self.command, self.params, self.on_result = command, params, on_result
        self.attempts, self.sent_at = 0, 0.0


class MavlinkVehicle:
    """One vehicle over one MAVLink link, driven from its own I/O thread."""

    def __init__(self, config: VehicleConfig = VehicleConfig(), logger=None, name: str = ''):
        self.config = config
        self.name = name or config.url
        # Anything with debug/info/warning/error(str): a logging.Logger or an rclpy logger.
        self._log = logger or logging.getLogger(f'{__name__}.{self.name}')
        self._key = signing_key_bytes(config.signing_key) if config.signing_key else None
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._conn = None  # owned by the I/O thread
        self._fresh_conn = False
        self._t0 = time.monotonic()
        self._next_connect = 0.0
        # Vehicle, as last reported.
        self._sysid = config.target_system
        self._compid = 1
        self._last_hb: float | None = None
        self._hb_count = 0
        self._link = 'never'
        self._mode, self._armed = '', False
        self._volts = self._remaining = NAN
        self._geo: Geodetic | None = None
        self._enu = (NAN, NAN, NAN)
        self._rel_alt = self._speed = NAN
        self._home: Geodetic | None = None
        self._origin = Geodetic(*config.map_origin) if config.map_origin is not None else None
        self._statustext = ''
        # Bridge.
        self._phase, self._error = 'connecting', ''
        self._goal: _Goal | None = None
        self._goal_seq = 0
        self._handled_goal = 0
        self._target: tuple[float, float] | None = None
        self._arrival: Arrival | None = None
        self._odometer, self._anchor, self._leg_start = 0.0, None, 0.0
        self._queue: collections.deque[_Command] = collections.deque()
        self._command: _Command | None = None
        self._next_gcs_hb = self._next_home = self._next_try = self._next_setpoint = 0.0
        self._home_pending = False
        self._phase_since = 0.0
        self._hb_at_phase = 0
        self._refusals: collections.deque[str] = collections.deque(maxlen=MAX_REPORTS)
        self._prearm: collections.deque[str] = collections.deque(maxlen=MAX_REPORTS)
        self._link_losses, self._recovery = 0, ''

    # ---- the node's side: non-blocking -------------------------------------------------

    def start(self) -> MavlinkVehicle:
        """Start the I/O thread (connecting happens there, so this returns at once)."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name=f'mavlink {self.name}',
                                            daemon=True)
            self._thread.start()
        return self

    def close(self, timeout_s: float = 5.0):
        """Stop the I/O thread, which closes the link (the vehicle keeps doing what it does:
        land() first to end a flight)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.close()

    def goto(self, east: float, north: float) -> int:
        """Fly to map-frame (east, north) at altitude_m, taking off first if needed; the
        goal's id, which `state.arrival.goal` carries once there."""
        east, north = float(east), float(north)
        if not (math.isfinite(east) and math.isfinite(north)):
            raise ValueError(f'target must be finite, got ({east}, {north})')
        return self._set_goal('goto', east, north)

    def goto_cell(self, grid, cell: int) -> int:
        """goto() the centre of a grid cell (`grid.centre(cell)` -> (x, y), e.g. a Grid)."""
        east, north = grid.centre(cell)
        return self.goto(east, north)

    def land(self) -> int:
        """Land where the vehicle is (nothing to do on the ground); the goal's id."""
        return self._set_goal('land')

    @property
    def state(self) -> VehicleState:
        with self._cond:
            return self._snapshot()

    def wait_for(self, predicate, timeout_s: float) -> VehicleState:
        """Block until predicate(state) holds, or TimeoutError; for scripts and tests, never
        for a node's callbacks."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                state = self._snapshot()
                if predicate(state):
                    return state
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f'{self.name}: condition not met in {timeout_s} s; {state}')
                self._cond.wait(min(left, 0.1))

    def _set_goal(self, kind, east=NAN, north=NAN) -> int:
        with self._cond:
            self._goal_seq += 1
            self._goal = _Goal(self._goal_seq, kind, east, north)
            self._cond.notify_all()
            return self._goal_seq

    def _snapshot(self) -> VehicleState:
        since = math.inf if self._last_hb is None else time.monotonic() - self._last_hb
        return VehicleState(
            link=self._link, seconds_since_heartbeat=since, phase=self._phase, mode=self._mode,
            armed=self._armed, battery_voltage=self._volts, battery_remaining=self._remaining,
            position=self._enu, altitude_m=self._rel_alt, ground_speed_m_s=self._speed,
            home=self._home, map_origin=self._origin,
            goal=self._goal.id if self._goal else 0, target=self._target,
            arrival=self._arrival, odometer_m=self._odometer,
            arm_refusals=tuple(self._refusals), prearm_texts=tuple(self._prearm),
            link_losses=self._link_losses, recovery=self._recovery,
            statustext=self._statustext, error=self._error)

    # ---- the I/O thread ---------------------------------------------------------------

    def _run(self):
        try:
            while not self._stop.is_set():
                if self._conn is None and not self._connect():
                    self._stop.wait(0.05)
                    continue
                msgs = self._receive()
                with self._cond:
                    now = time.monotonic()
                    for msg in msgs:
                        self._handle(msg, now)
                    self._tick(now)
                    self._cond.notify_all()
        except Exception as e:  # a bug or a bad URL must show in the state, not vanish
            with self._cond:
                self._fail(f'I/O thread stopped: {e!r}')
                self._cond.notify_all()
        finally:
            if self._conn is not None:
                self._conn.close()
                self._conn = None

    def _connect(self) -> bool:
        now = time.monotonic()
        if now < self._next_connect:
            return False
        self._next_connect = now + self.config.reconnect_s
        try:
            # One TCP attempt per call (retries=0), this loop paces them; autoreconnect makes
            # pymavlink redial at EOF instead of reporting it on every read.
            conn = mavutil.mavlink_connection(
                self.config.url, baud=self.config.baud, source_system=self.config.source_system,
                source_component=self.config.source_component, autoreconnect=True, retries=0)
        except OSError as e:
            self._log.debug(f'{self.name}: cannot open {self.config.url}: {e}')
            return False
        if conn.WIRE_PROTOCOL_VERSION != '2.0':
            # pymavlink starts in MAVLink 1 and replaces its encoder (dropping any signing
            # setup) at the first MAVLink 2 byte: switch now, the way it would.
            conn.auto_mavlink_version(bytes([253]))
        if self._key is not None:
            # Unsigned messages from the vehicle are accepted only while installing the key:
            # the vehicle cannot sign before it has it.
            conn.setup_signing(self._key, sign_outgoing=True,
                               allow_unsigned_callback=(lambda mav, msg_id: True)
                               if self.config.install_signing_key else None)
        self._conn, self._fresh_conn = conn, True
        self._log.info(f'{self.name}: opened {self.config.url}')
        return True

    def _receive(self) -> list:
        try:
            first = self._conn.recv_match(blocking=True, timeout=0.02)
            msgs = []
            while first is not None and len(msgs) < 200:
                msgs.append(first)
                first = self._conn.recv_msg()
            return msgs
        except OSError as e:
            self._log.warning(f'{self.name}: link error {e}; reconnecting')
            self._conn.close()
            self._conn = None
            return []

    def _send(self, fn, *args):
        try:
            fn(*args)
        except OSError as e:
            self._log.warning(f'{self.name}: send failed: {e}')

    # ---- incoming messages ------------------------------------------------------------

    def _handle(self, msg, now):
        kind = msg.get_type()
        if kind == 'BAD_DATA':
            return
        src = msg.get_srcSystem()
        if kind == 'HEARTBEAT':
            if msg.autopilot == M.MAV_AUTOPILOT_INVALID or (self._sysid is not None
                                                            and src != self._sysid):
                return
            if self._last_hb is not None and msg.get_srcComponent() != self._compid:
                return
            self._on_heartbeat(msg, now)
        elif src != self._sysid:
            return
        elif kind == 'COMMAND_ACK':
            self._on_ack(msg, now)
        elif kind == 'GLOBAL_POSITION_INT':
            self._on_position(msg)
        elif kind == 'HOME_POSITION':
            self._on_home(msg)
        elif kind == 'SYS_STATUS':
            self._volts = NAN if msg.voltage_battery == 0xFFFF else msg.voltage_battery / 1000.0
            self._remaining = NAN if msg.battery_remaining < 0 else msg.battery_remaining / 100.0
        elif kind == 'STATUSTEXT':
            self._on_statustext(msg)

    def _on_heartbeat(self, msg, now):
        self._sysid, self._compid = msg.get_srcSystem(), msg.get_srcComponent()
        self._mode = mavutil.mode_string_v10(msg)
        self._armed = bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        silence = now - self._last_hb if self._last_hb is not None else 0.0
        self._last_hb = now
        self._hb_count += 1
        if self._link == 'lost':
            self._link = 'ok'
            self._recover(now, silence)
        elif self._link == 'never':
            self._link = 'ok'
            self._log.info(f'{self.name}: vehicle {self._sysid}/{self._compid} '
                           f'{self._mode} {"armed" if self._armed else "disarmed"}')
            self._enter('idle', now)
        if self._fresh_conn:
            self._fresh_conn = False
            if self.config.install_signing_key:
                # SETUP_SIGNING has no ACK; ArduPilot refuses it while armed (it says so in a
                # STATUSTEXT).
                stamp = int((time.time() - 1420070400) * 1e5)  # 10 us units since 2015-01-01
                self._send(self._conn.mav.setup_signing_send, self._sysid, self._compid,
                           self._key, stamp)
            self._request_telemetry()

    def _request_telemetry(self):
        interval_us = 1e6 / self.config.telemetry_hz
        for msg_id, us in ((M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, interval_us),
                           (M.MAVLINK_MSG_ID_SYS_STATUS, 1e6)):
            self._command_long(M.MAV_CMD_SET_MESSAGE_INTERVAL, (msg_id, us))

    def _on_position(self, msg):
        if msg.lat == 0 and msg.lon == 0:  # no fix yet
            return
        self._geo = Geodetic(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3)
        self._rel_alt = msg.relative_alt * 1e-3
        self._speed = math.hypot(msg.vx, msg.vy) * 1e-2
        if self._origin is None:
            return
        self._enu = geodetic_to_enu(self._origin, *self._geo)
        if not self._armed:
            self._anchor = None
            return
        # Sum steps of at least 0.5 m: hover jitter of centimetres must not spend budget.
        if self._anchor is None:
            self._anchor = self._enu
        else:
            step = math.dist(self._enu, self._anchor)
            if step >= 0.5:
                self._odometer += step
                self._anchor = self._enu

    def _on_home(self, msg):
        self._home = Geodetic(msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
        if self._origin is None:
            half = -self.config.grid_resolution_m / 2.0
            self._origin = Geodetic(*enu_to_geodetic(self._home, half, half, 0.0))
            self._log.info(f'{self.name}: home {self._home}; map origin {self._origin}')

    def _on_statustext(self, msg):
        text = msg.text.rstrip('\x00')
        self._statustext = text
        if text.startswith(('PreArm:', 'Arm:')) and (not self._prearm or self._prearm[-1] != text):
            self._prearm.append(text)
        if msg.severity <= M.MAV_SEVERITY_ERROR:
            self._log.error(f'{self.name}: vehicle says: {text}')
        elif msg.severity <= M.MAV_SEVERITY_WARNING:
            self._log.warning(f'{self.name}: vehicle says: {text}')
        else:
            self._log.info(f'{self.name}: vehicle says: {text}')

    # ---- commands -----------------------------------------------------------------------

    def _command_long(self, command, params=(), on_result=None, first=False):
        """Queue a COMMAND_LONG; on_result(MAV_RESULT or None for no ACK) runs on its ACK;
        by default anything but ACCEPTED is an error."""
        params = tuple(float(p) for p in params) + (0.0,) * (7 - len(params))
        cmd = _Command(command, params, on_result or self._require_accepted(command))
        if first:
            self._queue.appendleft(cmd)
        else:
            self._queue.append(cmd)
        self._service_commands(time.monotonic())

    def _require_accepted(self, command):
        def check(result):
            if result != M.MAV_RESULT_ACCEPTED:
                self._fail(self._refusal(command, result))
        return check

    def _refusal(self, command, result) -> str:
        if result is None:
            return (f'no COMMAND_ACK for {_name("MAV_CMD", command)} after '
                    f'{1 + self.config.command_retries} tries')
        return f'{_name("MAV_CMD", command)} refused: {_name("MAV_RESULT", result)}'

    def _service_commands(self, now):
        if self._link != 'ok' or self._conn is None:
            return
        cmd = self._command
        if cmd is None:
            if not self._queue:
                return
            cmd = self._command = self._queue.popleft()
        elif now - cmd.sent_at < self.config.command_timeout_s:
            return
        elif cmd.attempts > self.config.command_retries:
            self._command = None
            self._log.warning(f'{self.name}: {self._refusal(cmd.command, None)}')
            cmd.on_result(None)
            self._service_commands(now)
            return
        # confirmation = 0 on the first try, then counts the resends (MAVLink command protocol).
        self._send(self._conn.mav.command_long_send, self._sysid, self._compid, cmd.command,
                   min(cmd.attempts, 255), *cmd.params)
        cmd.attempts += 1
        cmd.sent_at = now

    def _on_ack(self, msg, now):
        cmd = self._command
        if cmd is None or msg.command != cmd.command:
            return
        # ArduPilot addresses ACKs to the sender; 0 would be a broadcast.
        if msg.target_system not in (0, self.config.source_system):
            return
        if msg.result == M.MAV_RESULT_IN_PROGRESS:
            cmd.sent_at = now
            return
        self._command = None
        self._log.debug(f'{self.name}: {_name("MAV_CMD", cmd.command)} -> '
                        f'{_name("MAV_RESULT", msg.result)}')
        cmd.on_result(msg.result)
        self._service_commands(now)

    # ---- the flight -------------------------------------------------------------------

    def _enter(self, phase, now):
        if phase != self._phase:
            self._log.info(f'{self.name}: {self._phase} -> {phase}')
        self._phase, self._phase_since, self._hb_at_phase = phase, now, self._hb_count

    def _fail(self, why):
        self._error = why
        self._log.error(f'{self.name}: {why}')
        self._queue.clear()
        self._home_pending = False
        self._enter('failed', time.monotonic())

    def _heartbeats_since_phase(self) -> int:
        # A heartbeat received right after an ACK may predate it: only the second one after
        # a phase change is trusted to show the vehicle's new armed state.
        return self._hb_count - self._hb_at_phase

    def _tick(self, now):
        if self._conn is not None and now >= self._next_gcs_hb:
            self._next_gcs_hb = now + self.config.gcs_heartbeat_s
            self._send(self._conn.mav.heartbeat_send, M.MAV_TYPE_ONBOARD_CONTROLLER,
                       M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE)
        if self._link == 'ok' and now - self._last_hb > self.config.heartbeat_timeout_s:
            self._link = 'lost'
            self._link_losses += 1
            self._log.warning(f'{self.name}: link lost (no heartbeat for '
                              f'{now - self._last_hb:.1f} s)')
        if self._link != 'ok':
            return
        self._service_commands(now)
        if self._home is None and not self._home_pending and now >= self._next_home:
            self._home_pending = True
            self._command_long(M.MAV_CMD_REQUEST_MESSAGE, (M.MAVLINK_MSG_ID_HOME_POSITION,),
                               on_result=self._on_home_requested)
        self._advance(now)

    def _on_home_requested(self, result):
        # Any answer only means "not yet" until HOME_POSITION itself arrives: ask again.
        self._home_pending = False
        self._next_home = time.monotonic() + self.config.home_request_s

    def _recover(self, now, silence):
        policy = self.config.link_policy
        self._recovery = policy
        self._log.warning(f'{self.name}: link back after {silence:.1f} s without heartbeat, '
                          f'in {self._phase}; policy {policy}')
        if self._command is not None:
            self._command.sent_at = now - self.config.command_timeout_s  # resend now
            self._command.attempts = min(self._command.attempts, 1)
        if policy == 'land':
            self._goal_seq += 1
            self._goal = _Goal(self._goal_seq, 'land')
        else:
            self._next_setpoint = now

    def _advance(self, now):
        goal = self._goal
        if goal is None:
            return
        if goal.id != self._handled_goal:
            self._handled_goal = goal.id
            self._new_goal(goal, now)
        if self._phase == 'failed':
            return
        if goal.kind == 'land':
            self._advance_land(now)
            return
        if self._phase in ('idle', 'landed'):
            self._refusals.clear()
            self._prearm.clear()
            self._next_try = now
            self._enter('preflight', now)
        if self._phase == 'preflight':
            self._preflight(now)
        elif self._phase == 'takeoff':
            self._climb(now)
        elif self._phase in ('hover', 'flying', 'arrived'):
            self._fly(goal, now)

    def _new_goal(self, goal, now):
        if self._phase == 'failed':
            self._error = ''
            self._enter('hover' if self._airborne() else 'idle', now)
            self._request_telemetry()
        if self._phase == 'preflight' and goal.kind == 'land':
            self._queue.clear()  # abandon the arming sequence
        if goal.kind == 'goto':
            self._target = (goal.east, goal.north)

    def _airborne(self) -> bool:
        return self._armed and self._rel_alt >= 0.5 * self.config.altitude_m

    def _advance_land(self, now):
        if self._phase == 'landing':
            if not self._armed and self._heartbeats_since_phase() >= 2:
                self._enter('landed', now)
        elif self._armed or self._phase in ('takeoff', 'hover', 'flying', 'arrived'):
            if self._command is None and not self._queue:
                self._command_long(M.MAV_CMD_NAV_LAND, on_result=self._on_land_result)
        elif self._phase != 'landed':
            self._enter('landed', now)

    def _on_land_result(self, result):
        if result == M.MAV_RESULT_ACCEPTED:
            self._enter('landing', time.monotonic())
        else:
            self._fail(self._refusal(M.MAV_CMD_NAV_LAND, result))

    def _preflight(self, now):
        cfg = self.config
        if self._command is not None or self._queue or now < self._next_try:
            return
        if now - self._phase_since > cfg.arm_timeout_s:
            last = self._prearm[-1] if self._prearm else (self._refusals[-1] if self._refusals
                                                          else 'no refusal reported')
            self._fail(f'not armed after {cfg.arm_timeout_s:g} s ({len(self._refusals)} '
                       f'refusals; last: {last})')
            return
        if self._home is None or self._origin is None or self._geo is None:
            return  # no position estimate yet: HOME_POSITION is still being requested
        if self._mode == 'GUIDED' and self._armed and \
                self._rel_alt >= cfg.takeoff_fraction * cfg.altitude_m:
            self._takeoff_done(now)  # already up there (e.g. a bridge restarted in flight)
            return
        # The whole sequence is sent again after any refusal: a mode set from a stale
        # heartbeat's point of view costs one ACK round trip, a skipped one a refused arming.
        self._command_long(M.MAV_CMD_DO_SET_MODE,
                           (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, COPTER_GUIDED),
                           on_result=self._on_mode_result)

    def _retry_preflight(self, command, result):
        self._refusals.append(_name('MAV_RESULT', result) if result is not None else 'no ACK')
        self._log.warning(f'{self.name}: {self._refusal(command, result)}; '
                          f'retrying in {self.config.arm_retry_s:g} s')
        self._next_try = time.monotonic() + self.config.arm_retry_s

    def _flying_wanted(self) -> bool:
        # An ACK can answer a command of a goal the node has since replaced by land().
        return self._goal is not None and self._goal.kind == 'goto'

    def _on_mode_result(self, result):
        if not self._flying_wanted():
            return
        if result == M.MAV_RESULT_ACCEPTED:
            self._command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, (1,), on_result=self._on_arm_result,
                               first=True)
        else:
            self._retry_preflight(M.MAV_CMD_DO_SET_MODE, result)

    def _on_arm_result(self, result):
        if not self._flying_wanted():
            return
        if result == M.MAV_RESULT_ACCEPTED:
            # At once, from the ACK handler: an armed Copter idling on the ground disarms.
            self._command_long(M.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, self.config.altitude_m),
                               on_result=self._on_takeoff_result, first=True)
        else:
            self._retry_preflight(M.MAV_CMD_COMPONENT_ARM_DISARM, result)

    def _on_takeoff_result(self, result):
        if result == M.MAV_RESULT_ACCEPTED:
            self._enter('takeoff', time.monotonic())
        else:
            self._retry_preflight(M.MAV_CMD_NAV_TAKEOFF, result)

    def _climb(self, now):
        cfg = self.config
        if self._rel_alt >= cfg.takeoff_fraction * cfg.altitude_m:
            self._takeoff_done(now)
        elif not self._armed and self._heartbeats_since_phase() >= 2:
            self._log.warning(f'{self.name}: disarmed during the takeoff; arming again')
            self._next_try = now + cfg.arm_retry_s
            self._enter('preflight', now)
        elif now - self._phase_since > cfg.takeoff_timeout_s:
            self._fail(f'takeoff not at {cfg.takeoff_fraction * cfg.altitude_m:.1f} m after '
                       f'{cfg.takeoff_timeout_s:g} s (at {self._rel_alt:.1f} m)')

    def _takeoff_done(self, now):
        self._leg_start = self._odometer
        self._enter('hover', now)
        if self.config.speed_m_s is not None:
            self._command_long(M.MAV_CMD_DO_CHANGE_SPEED, (1, self.config.speed_m_s, -1))

    def _fly(self, goal, now):
        cfg = self.config
        if not self._armed and self._heartbeats_since_phase() >= 2:
            self._fail(f'vehicle disarmed in flight (mode {self._mode})')
            return
        if self._mode != 'GUIDED' and self._heartbeats_since_phase() >= 2:
            # A pilot or the vehicle's own failsafe took over: do not fight it.
            self._fail(f'vehicle left GUIDED for {self._mode}')
            return
        if self._arrival is not None and self._arrival.goal == goal.id:
            return
        if self._phase != 'flying':
            self._enter('flying', now)
            self._next_setpoint = now
        if now >= self._next_setpoint:
            self._next_setpoint = now + cfg.setpoint_period_s
            self._send_setpoint(goal)
        dist = math.hypot(self._enu[0] - goal.east, self._enu[1] - goal.north)
        slow = cfg.arrival_speed_m_s is None or self._speed <= cfg.arrival_speed_m_s
        if dist <= cfg.arrival_radius_m and slow and \
                abs(self._rel_alt - cfg.altitude_m) <= cfg.arrival_radius_m:
            self._arrival = Arrival(goal.id, self._enu, self._odometer - self._leg_start, now)
            self._leg_start = self._odometer
            self._log.info(f'{self.name}: arrived at ({goal.east:.1f}, {goal.north:.1f}) '
                           f'{dist:.2f} m off, leg {self._arrival.leg_m:.1f} m')
            self._enter('arrived', now)

    def _send_setpoint(self, goal):
        lat, lon, _ = enu_to_geodetic(self._origin, goal.east, goal.north, 0.0)
        self._send(self._conn.mav.set_position_target_global_int_send,
                   int((time.monotonic() - self._t0) * 1000) & 0xFFFFFFFF, self._sysid,
                   self._compid, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, POSITION_ONLY,
                   round(lat * 1e7), round(lon * 1e7), self.config.altitude_m,
                   0, 0, 0, 0, 0, 0, 0, 0)
