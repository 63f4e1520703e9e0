"""Fly one ArduPilot Copter over MAVLink to map-frame targets: the core of mavlink_bridge.

No ROS here: the bridge node constructs a `MavlinkVehicle`, calls `start()`, `goto()`,
`goto_cell()`, `land()` and `close()`, and reads the `state` snapshot from its timers. All
calls return at once; the MAVLink I/O runs on the vehicle's own daemon thread, which is the
only user of the link (mavlink_link.MavlinkLink: connection, heartbeats, telemetry requests,
commands and their ACKs, signing; the node never touches it).

The flight, in MAVLink messages (ArduPilot Copter, as MAVROS and MAVProxy drive it):

- A refused command is an error carrying the MAV_RESULT name (`state.error`, phase
  'failed'); a new goal tries again.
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
- land(): MAV_CMD_NAV_LAND; phase 'landing' from the moment it is sent, 'landed' once the
  heartbeats say disarmed (Copter disarms itself after touchdown), whatever the goal by then.
- goto() while landing (NAV_LAND sent, acknowledged or not) takes control back: while the
  vehicle is still above half the flight altitude, GUIDED again and on to the target; lower,
  the landing is let finish and the vehicle takes off again as from the ground. A Copter
  switched to GUIDED just before touchdown would sit armed on the ground taking no targets
  (GUIDED ignores them while landed) until it disarms, so near the ground waiting is the
  robust choice. A NAV_LAND answer that comes after a goto replaced the land is ignored.
- Link: while it is lost, goals wait. When heartbeats return, `link_policy` 'resume'
  resends the target; 'land' lands. `state.recoveries` counts the returns and
  `state.recovery` names the policy applied at the last one.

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
import logging
import math
import threading
import time
from dataclasses import dataclass

from pymavlink import mavutil

from .geo import Geodetic, enu_to_geodetic, geodetic_to_enu
from .mavlink_link import MavlinkLink, mav_name, signing_key_bytes

__all__ = ['Arrival', 'MavlinkVehicle', 'VehicleConfig', 'VehicleState', 'signing_key_bytes']

M = mavutil.mavlink
COPTER_GUIDED = 4
NAN = float('nan')
LINK_POLICIES = ('resume', 'land')
MAX_REPORTS = 20  # refusals / pre-arm texts kept in the state
AIRBORNE = ('takeoff', 'hover', 'flying', 'arrived')


@dataclass(frozen=True)
class VehicleConfig:
    """Settings of one vehicle and its link (mavlink_link); times in wall seconds."""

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
    signing_key: bytes | str | None = None  # see signing_key_bytes
    install_signing_key: bool = False

    def __post_init__(self):
        if self.link_policy not in LINK_POLICIES:
            raise ValueError(f'link_policy must be one of {LINK_POLICIES}, '
                             f'got {self.link_policy!r}')
        if self.install_signing_key and self.signing_key is None:
            raise ValueError('install_signing_key needs a signing_key')
        if self.signing_key:
            signing_key_bytes(self.signing_key)  # a bad key fails here, not on the I/O thread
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
    recoveries: int  # link returns handled (each applies link_policy): compare to spot a new one
    recovery: str  # policy applied at the last link return: '', 'resume' or 'land'
    statustext: str  # the latest STATUSTEXT
    error: str  # '' unless phase is 'failed'


@dataclass(frozen=True)
class _Goal:
    id: int
    kind: str  # 'goto' or 'land'
    east: float = NAN
    north: float = NAN


class MavlinkVehicle:
    """One vehicle over one MAVLink link, driven from its own I/O thread."""

    def __init__(self, config: VehicleConfig = VehicleConfig(), logger=None, name: str = ''):
        self.config = config
        self.name = name or config.url
        # Anything with debug/info/warning/error(str): a logging.Logger or an rclpy logger.
        self._log = logger or logging.getLogger(f'{__name__}.{self.name}')
        self._mav = MavlinkLink(config, self._log, self.name, on_up=self._on_link_up,
                                on_back=self._on_link_back, on_message=self._handle,
                                on_error=self._fail)
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        # Vehicle, as last reported (mode and armed: self._mav).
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
        self._next_try = self._next_setpoint = 0.0
        self._phase_since = 0.0
        self._hb_at_phase = 0
        self._refusals: collections.deque[str] = collections.deque(maxlen=MAX_REPORTS)
        self._prearm: collections.deque[str] = collections.deque(maxlen=MAX_REPORTS)
        self._recoveries, self._recovery = 0, ''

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
        mav = self._mav
        since = math.inf if mav.last_heartbeat is None else time.monotonic() - mav.last_heartbeat
        return VehicleState(
            link=mav.state, seconds_since_heartbeat=since, phase=self._phase, mode=mav.mode,
            armed=mav.armed, battery_voltage=self._volts, battery_remaining=self._remaining,
            position=self._enu, altitude_m=self._rel_alt, ground_speed_m_s=self._speed,
            home=self._home, map_origin=self._origin,
            goal=self._goal.id if self._goal else 0, target=self._target,
            arrival=self._arrival, odometer_m=self._odometer,
            arm_refusals=tuple(self._refusals), prearm_texts=tuple(self._prearm),
            link_losses=mav.losses, recoveries=self._recoveries, recovery=self._recovery,
            statustext=self._statustext, error=self._error)

    # ---- the I/O thread ---------------------------------------------------------------

    def _run(self):
        try:
            while not self._stop.is_set():
                msgs = self._mav.receive()
                if msgs is None:  # not connected (yet)
                    self._stop.wait(0.05)
                    continue
                with self._cond:
                    now = time.monotonic()
                    for msg in msgs:
                        self._mav.handle(msg, now)
                    self._mav.tick(now)
                    if self._mav.state == 'ok':
                        self._advance(now)
                    self._cond.notify_all()
        except Exception as e:  # a bug or a bad URL must show in the state, not vanish
            with self._cond:
                self._fail(f'I/O thread stopped: {e!r}')
                self._cond.notify_all()
        finally:
            self._mav.close()

    # ---- from the link ------------------------------------------------------------------

    def _on_link_up(self, now):
        self._enter('idle', now)

    def _on_link_back(self, now, silence):
        policy = self.config.link_policy
        self._recoveries += 1
        self._recovery = policy
        self._log.warning(f'{self.name}: link back after {silence:.1f} s without heartbeat, '
                          f'in {self._phase}; policy {policy}')
        if policy == 'land':
            self._goal_seq += 1
            self._goal = _Goal(self._goal_seq, 'land')
        else:
            self._next_setpoint = now

    def _handle(self, msg, now):
        kind = msg.get_type()
        if kind == 'GLOBAL_POSITION_INT':
            self._on_position(msg)
        elif kind == 'HOME_POSITION':
            self._on_home(msg)
        elif kind == 'SYS_STATUS':
            self._volts = NAN if msg.voltage_battery == 0xFFFF else msg.voltage_battery / 1000.0
            self._remaining = NAN if msg.battery_remaining < 0 else msg.battery_remaining / 100.0
        elif kind == 'STATUSTEXT':
            self._on_statustext(msg)

    def _on_position(self, msg):
        if msg.lat == 0 and msg.lon == 0:  # no fix yet
            return
        self._geo = Geodetic(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3)
        self._rel_alt = msg.relative_alt * 1e-3
        self._speed = math.hypot(msg.vx, msg.vy) * 1e-2
        if self._origin is None:
            return
        self._enu = geodetic_to_enu(self._origin, *self._geo)
        if not self._mav.armed:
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

    # ---- the flight -------------------------------------------------------------------

    def _command(self, command, params=(), on_result=None, first=False):
        """Queue a COMMAND_LONG; by default anything but ACCEPTED is an error."""
        self._mav.command(command, params, on_result or self._require_accepted(command), first)

    def _require_accepted(self, command):
        def check(result):
            if result != M.MAV_RESULT_ACCEPTED:
                self._fail(self._mav.refusal(command, result))
        return check

    def _enter(self, phase, now):
        if phase != self._phase:
            self._log.info(f'{self.name}: {self._phase} -> {phase}')
        self._phase, self._phase_since, self._hb_at_phase = phase, now, self._mav.heartbeats

    def _fail(self, why):
        self._error = why
        self._log.error(f'{self.name}: {why}')
        self._mav.clear_queue()
        self._enter('failed', time.monotonic())

    def _heartbeats_since_phase(self) -> int:
        # A heartbeat received right after an ACK may predate it: only the second one after
        # a phase change is trusted to show the vehicle's new armed state.
        return self._mav.heartbeats - self._hb_at_phase

    def _disarmed(self) -> bool:
        return not self._mav.armed and self._heartbeats_since_phase() >= 2

    def _advance(self, now):
        goal = self._goal
        if goal is None:
            return
        if goal.id != self._handled_goal:
            self._handled_goal = goal.id
            self._new_goal(goal, now)
        if self._phase == 'failed':
            return
        if self._phase == 'landing' and self._disarmed():
            self._enter('landed', now)  # whatever the goal: a goto takes off again from here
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
        elif self._phase == 'landing':
            self._retake(now)
        elif self._phase in ('hover', 'flying', 'arrived'):
            self._fly(goal, now)

    def _new_goal(self, goal, now):
        if self._phase == 'failed':
            self._error = ''
            self._enter('hover' if self._airborne() else 'idle', now)
            self._mav.request_telemetry()
        if self._phase == 'preflight' and goal.kind == 'land':
            self._mav.clear_queue()  # abandon the arming sequence
        if goal.kind == 'goto':
            self._target = (goal.east, goal.north)

    def _airborne(self) -> bool:
        return self._mav.armed and self._rel_alt >= 0.5 * self.config.altitude_m

    def _flying_wanted(self) -> bool:
        # An ACK can answer a command of a goal the node has since replaced.
        return self._goal is not None and self._goal.kind == 'goto'

    def _advance_land(self, now):
        if self._phase in ('landing', 'landed'):
            return
        if self._mav.armed or self._phase in AIRBORNE:
            # Sent once nothing else is pending, so that no earlier command's answer moves
            # the phase after this; 'landing' at once: the vehicle may be descending before
            # its ACK, and a goto arriving meanwhile must know.
            if not self._mav.busy:
                self._command(M.MAV_CMD_NAV_LAND, on_result=self._on_land_result)
                self._enter('landing', now)
        else:
            self._enter('landed', now)

    def _on_land_result(self, result):
        # Accepted: already 'landing'. Refused after a goto replaced the land: ignored, as
        # that goto takes control back anyway.
        if result != M.MAV_RESULT_ACCEPTED and not self._flying_wanted():
            self._fail(self._mav.refusal(M.MAV_CMD_NAV_LAND, result))

    def _retake(self, now):
        # A goto while landing: GUIDED again only while clearly in the air (see the module
        # docstring); lower, the landing ends in 'landed' and the ground sequence follows.
        # Waits for a NAV_LAND still in flight: GUIDED must be the last word.
        if self._mav.busy or not self._airborne():
            return
        self._log.info(f'{self.name}: goto while landing, at {self._rel_alt:.1f} m: GUIDED again')
        self._command(M.MAV_CMD_DO_SET_MODE, (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, COPTER_GUIDED),
                      on_result=self._on_retake_result)

    def _on_retake_result(self, result):
        if result == M.MAV_RESULT_ACCEPTED:
            if self._phase == 'landing':
                # Hovering in GUIDED, whatever the goal now: a land goal lands from there.
                self._takeoff_done(time.monotonic())
        elif self._flying_wanted():
            self._fail(self._mav.refusal(M.MAV_CMD_DO_SET_MODE, result))

    def _preflight(self, now):
        cfg = self.config
        if self._mav.busy or now < self._next_try:
            return
        if now - self._phase_since > cfg.arm_timeout_s:
            last = self._prearm[-1] if self._prearm else (self._refusals[-1] if self._refusals
                                                          else 'no refusal reported')
            self._fail(f'not armed after {cfg.arm_timeout_s:g} s ({len(self._refusals)} '
                       f'refusals; last: {last})')
            return
        if self._home is None or self._origin is None or self._geo is None:
            return  # no position estimate yet: HOME_POSITION is still being requested
        if self._mav.mode == 'GUIDED' and self._mav.armed and \
                self._rel_alt >= cfg.takeoff_fraction * cfg.altitude_m:
            self._takeoff_done(now)  # already up there (e.g. a bridge restarted in flight)
            return
        # The whole sequence is sent again after any refusal: a mode set from a stale
        # heartbeat's point of view costs one ACK round trip, a skipped one a refused arming.
        self._command(M.MAV_CMD_DO_SET_MODE, (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, COPTER_GUIDED),
                      on_result=self._on_mode_result)

    def _retry_preflight(self, command, result):
        self._refusals.append(mav_name('MAV_RESULT', result) if result is not None else 'no ACK')
        self._log.warning(f'{self.name}: {self._mav.refusal(command, result)}; '
                          f'retrying in {self.config.arm_retry_s:g} s')
        self._next_try = time.monotonic() + self.config.arm_retry_s

    def _on_mode_result(self, result):
        if not self._flying_wanted():
            return
        if result == M.MAV_RESULT_ACCEPTED:
            self._command(M.MAV_CMD_COMPONENT_ARM_DISARM, (1,), on_result=self._on_arm_result,
                          first=True)
        else:
            self._retry_preflight(M.MAV_CMD_DO_SET_MODE, result)

    def _on_arm_result(self, result):
        if not self._flying_wanted():
            return
        if result == M.MAV_RESULT_ACCEPTED:
            # At once, from the ACK handler: an armed Copter idling on the ground disarms.
            self._command(M.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, self.config.altitude_m),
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
        elif self._disarmed():
            self._log.warning(f'{self.name}: disarmed during the takeoff; arming again')
            self._next_try = now + cfg.arm_retry_s
            self._enter('preflight', now)
        elif now - self._phase_since > cfg.takeoff_timeout_s:
            self._fail(f'takeoff not at {cfg.takeoff_fraction * cfg.altitude_m:.1f} m after '
                       f'{cfg.takeoff_timeout_s:g} s (at {self._rel_alt:.1f} m)')

    def _takeoff_done(self, now):
        # Also where a retaken landing resumes: a new GUIDED session runs at the vehicle's
        # default speed until told otherwise, and the next leg starts here.
        self._leg_start = self._odometer
        self._enter('hover', now)
        if self.config.speed_m_s is not None:
            self._command(M.MAV_CMD_DO_CHANGE_SPEED, (1, self.config.speed_m_s, -1))

    def _fly(self, goal, now):
        cfg = self.config
        if self._disarmed():
            self._fail(f'vehicle disarmed in flight (mode {self._mav.mode})')
            return
        if self._mav.mode != 'GUIDED' and self._heartbeats_since_phase() >= 2:
            # A pilot or the vehicle's own failsafe took over: do not fight it.
            self._fail(f'vehicle left GUIDED for {self._mav.mode}')
            return
        if self._arrival is not None and self._arrival.goal == goal.id:
            return
        if self._phase != 'flying':
            self._enter('flying', now)
            self._next_setpoint = now
        if now >= self._next_setpoint:
            self._next_setpoint = now + cfg.setpoint_period_s
            lat, lon, _ = enu_to_geodetic(self._origin, goal.east, goal.north, 0.0)
            self._mav.send_position_target(lat, lon, cfg.altitude_m)
        dist = math.hypot(self._enu[0] - goal.east, self._enu[1] - goal.north)
        slow = cfg.arrival_speed_m_s is None or self._speed <= cfg.arrival_speed_m_s
        if dist <= cfg.arrival_radius_m and slow and \
                abs(self._rel_alt - cfg.altitude_m) <= cfg.arrival_radius_m:
            self._arrival = Arrival(goal.id, self._enu, self._odometer - self._leg_start, now)
            self._leg_start = self._odometer
            self._log.info(f'{self.name}: arrived at ({goal.east:.1f}, {goal.north:.1f}) '
                           f'{dist:.2f} m off, leg {self._arrival.leg_m:.1f} m')
            self._enter('arrived', now)
