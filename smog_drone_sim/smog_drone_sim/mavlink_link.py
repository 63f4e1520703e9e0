"""The MAVLink link under mavlink_vehicle: connection, heartbeats, telemetry requests,
commands and signing, for one ArduPilot autopilot. No flight logic here.

- The bridge is MAVLink system `source_system` (245 by default; not 255, so a ground station
  keeps its usual id) and component MAV_COMP_ID_ONBOARD_COMPUTER, and sends HEARTBEAT
  (MAV_TYPE_ONBOARD_CONTROLLER) every `gcs_heartbeat_s`. ArduPilot's GCS failsafe watches
  only MAV_GCS_SYSID (SYSID_MYGCS before 4.7; 255 by default): set source_system=255 to
  make it watch the bridge.
- The vehicle is the first autopilot heard (HEARTBEAT from a component whose autopilot is
  not MAV_AUTOPILOT_INVALID), or `target_system`. On the first heartbeat of each connection
  the link asks for telemetry with MAV_CMD_SET_MESSAGE_INTERVAL (GLOBAL_POSITION_INT,
  SYS_STATUS), and until HOME_POSITION arrives asks for it with MAV_CMD_REQUEST_MESSAGE
  every `home_request_s` (ArduPilot ACKs the request but has no home until its EKF has an
  origin).
- Every COMMAND_LONG waits for its COMMAND_ACK: at most one command is in flight (ACKs
  name only the command id), a missing ACK is resent `command_retries` times with the
  confirmation field counting up, MAV_RESULT_IN_PROGRESS extends the wait.
- No vehicle HEARTBEAT for `heartbeat_timeout_s` -> 'lost'; commands wait (their retries
  are not spent on a dead link), and the one in flight is resent when heartbeats return.
- Signing: with `signing_key` every message sent is MAVLink 2 signed and unsigned or
  wrongly signed messages from the vehicle are dropped. `install_signing_key` first sends
  SETUP_SIGNING to the vehicle (use it only over a trusted link, e.g. USB or SITL SERIAL0,
  which ArduPilot never requires to be signed) and accepts unsigned messages on that link.
"""
from __future__ import annotations

import collections
import hashlib
import re
import time

from pymavlink import mavutil

__all__ = ['MavlinkLink', 'mav_name', 'signing_key_bytes']

M = mavutil.mavlink
POSITION_ONLY = (M.POSITION_TARGET_TYPEMASK_VX_IGNORE | M.POSITION_TARGET_TYPEMASK_VY_IGNORE
                 | M.POSITION_TARGET_TYPEMASK_VZ_IGNORE | M.POSITION_TARGET_TYPEMASK_AX_IGNORE
                 | M.POSITION_TARGET_TYPEMASK_AY_IGNORE | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE
                 | M.POSITION_TARGET_TYPEMASK_YAW_IGNORE
                 | M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)  # 0x0DF8
HEX_KEY = re.compile(r'[0-9a-fA-F]{64}')


def mav_name(enum: str, value: int) -> str:
    entry = M.enums[enum].get(value)
    return entry.name if entry is not None else f'{enum}({value})'


def signing_key_bytes(key) -> bytes:
    """A 32-byte MAVLink 2 secret key from 32 bytes, a str of exactly 64 hex digits, or any
    other str: a passphrase hashed with SHA-256 (MAVProxy's `signing setup` convention)."""
    if isinstance(key, str):
        if HEX_KEY.fullmatch(key):
            return bytes.fromhex(key)
        return hashlib.sha256(key.encode('utf-8')).digest()
    # Not bytes(key): bytes(32) would be a valid-looking key of 32 zeros.
    if isinstance(key, (bytes, bytearray, memoryview)) and len(key) == 32:
        return bytes(key)
    size = f'{len(key)} bytes' if isinstance(key, (bytes, bytearray, memoryview)) \
        else type(key).__name__
    raise ValueError(f'a MAVLink signing key is 32 bytes, 64 hex digits or a passphrase '
                     f'(str), got {size}')


class _Command:
    __slots__ = ('command', 'params', 'on_result', 'attempts', 'sent_at')

    def __init__(self, command, params, on_result):
        self.command, self.params, self.on_result = command, params, on_result
        self.attempts, self.sent_at = 0, 0.0


class MavlinkLink:
    """One connection to one autopilot, used only from its owner's I/O thread (under the
    owner's lock); `config` is a mavlink_vehicle.VehicleConfig, of which the link reads its
    link settings. The owner hears of it through callbacks: on_up(now) at the first
    heartbeat ever, on_back(now, silence_s) when heartbeats return after a loss,
    on_message(msg, now) for every other message of the vehicle, and on_error(why) when a
    telemetry request is refused or never answered."""

    def __init__(self, config, log, name, on_up, on_back, on_message, on_error):
        self.config, self._log, self.name = config, log, name
        self._on_up, self._on_back = on_up, on_back
        self._on_message, self._on_error = on_message, on_error
        self._key = signing_key_bytes(config.signing_key) if config.signing_key else None
        self._conn = None
        self._fresh_conn = False
        self._t0 = time.monotonic()
        self._next_connect = self._next_gcs_hb = self._next_home = 0.0
        self._queue: collections.deque[_Command] = collections.deque()
        self._command: _Command | None = None
        self._home_seen = self._home_pending = False
        # The vehicle, as its heartbeats say.
        self.sysid, self.compid = config.target_system, 1
        self.state = 'never'  # 'never', 'ok' or 'lost'
        self.last_heartbeat: float | None = None
        self.heartbeats = 0
        self.losses = 0
        self.mode, self.armed = '', False

    # ---- connection -------------------------------------------------------------------

    def receive(self) -> list | None:
        """The messages waiting (blocks up to 20 ms); None while there is no connection."""
        if self._conn is None and not self._connect():
            return None
        try:
            first = self._conn.recv_match(blocking=True, timeout=0.02)
            msgs = []
            while first is not None and len(msgs) < 200:
                msgs.append(first)
                first = self._conn.recv_msg()
            return msgs
        except OSError as e:
            self._log.warning(f'{self.name}: link error {e}; reconnecting')
            self.close()
            return []

    def close(self):
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    def _connect(self) -> bool:
        now = time.monotonic()
        if now < self._next_connect:
            return False
        self._next_connect = now + self.config.reconnect_s
        try:
            # One TCP attempt per call (retries=0), the I/O loop paces them; autoreconnect
            # makes pymavlink redial at EOF instead of reporting it on every read.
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

    def _send(self, fn, *args):
        try:
            fn(*args)
        except OSError as e:
            self._log.warning(f'{self.name}: send failed: {e}')

    def send_position_target(self, lat: float, lon: float, rel_alt_m: float):
        """A position-only SET_POSITION_TARGET_GLOBAL_INT (altitude above home); no ACK."""
        if self._conn is None:
            return
        self._send(self._conn.mav.set_position_target_global_int_send,
                   int((time.monotonic() - self._t0) * 1000) & 0xFFFFFFFF, self.sysid,
                   self.compid, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, POSITION_ONLY,
                   round(lat * 1e7), round(lon * 1e7), rel_alt_m, 0, 0, 0, 0, 0, 0, 0, 0)

    # ---- incoming -----------------------------------------------------------------------

    def handle(self, msg, now):
        kind = msg.get_type()
        if kind == 'BAD_DATA':
            return
        src = msg.get_srcSystem()
        if kind == 'HEARTBEAT':
            if msg.autopilot == M.MAV_AUTOPILOT_INVALID or (self.sysid is not None
                                                            and src != self.sysid):
                return
            if self.last_heartbeat is not None and msg.get_srcComponent() != self.compid:
                return
            self._on_heartbeat(msg, now)
            return
        if src != self.sysid:
            return
        if kind == 'COMMAND_ACK':
            self._on_ack(msg, now)
            return
        if kind == 'HOME_POSITION':
            self._home_seen = True
        self._on_message(msg, now)

    def _on_heartbeat(self, msg, now):
        self.sysid, self.compid = msg.get_srcSystem(), msg.get_srcComponent()
        self.mode = mavutil.mode_string_v10(msg)
        self.armed = bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        silence = now - self.last_heartbeat if self.last_heartbeat is not None else 0.0
        self.last_heartbeat = now
        self.heartbeats += 1
        if self.state == 'lost':
            self.state = 'ok'
            if self._command is not None:  # resend at once, with its retries back
                self._command.sent_at = now - self.config.command_timeout_s
                self._command.attempts = min(self._command.attempts, 1)
            self._on_back(now, silence)
        elif self.state == 'never':
            self.state = 'ok'
            self._log.info(f'{self.name}: vehicle {self.sysid}/{self.compid} '
                           f'{self.mode} {"armed" if self.armed else "disarmed"}')
            self._on_up(now)
        if self._fresh_conn:
            self._fresh_conn = False
            if self.config.install_signing_key:
                # SETUP_SIGNING has no ACK; ArduPilot refuses it while armed (it says so in a
                # STATUSTEXT).
                stamp = int((time.time() - 1420070400) * 1e5)  # 10 us units since 2015-01-01
                self._send(self._conn.mav.setup_signing_send, self.sysid, self.compid,
                           self._key, stamp)
            self.request_telemetry()

    def request_telemetry(self):
        interval_us = 1e6 / self.config.telemetry_hz
        for msg_id, us in ((M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, interval_us),
                           (M.MAVLINK_MSG_ID_SYS_STATUS, 1e6)):
            self.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, (msg_id, us), self._telemetry_answer)

    def _telemetry_answer(self, result):
        if result != M.MAV_RESULT_ACCEPTED:
            self._on_error(self.refusal(M.MAV_CMD_SET_MESSAGE_INTERVAL, result))

    # ---- the periodic part --------------------------------------------------------------

    def tick(self, now):
        """Heartbeat out, link loss, command resends and the home request."""
        if self._conn is not None and now >= self._next_gcs_hb:
            self._next_gcs_hb = now + self.config.gcs_heartbeat_s
            self._send(self._conn.mav.heartbeat_send, M.MAV_TYPE_ONBOARD_CONTROLLER,
                       M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE)
        if self.state == 'ok' and now - self.last_heartbeat > self.config.heartbeat_timeout_s:
            self.state = 'lost'
            self.losses += 1
            self._log.warning(f'{self.name}: link lost (no heartbeat for '
                              f'{now - self.last_heartbeat:.1f} s)')
        if self.state != 'ok':
            return
        self._service_commands(now)
        if not self._home_seen and not self._home_pending and now >= self._next_home:
            self._home_pending = True
            self.command(M.MAV_CMD_REQUEST_MESSAGE, (M.MAVLINK_MSG_ID_HOME_POSITION,),
                         self._home_answer)

    def _home_answer(self, result):
        # Any answer only means "not yet" until HOME_POSITION itself arrives: ask again.
        self._home_pending = False
        self._next_home = time.monotonic() + self.config.home_request_s

    # ---- commands -----------------------------------------------------------------------

    @property
    def busy(self) -> bool:
        """A command is in flight or queued."""
        return self._command is not None or bool(self._queue)

    def command(self, command, params, on_result, first=False):
        """Queue a COMMAND_LONG (at the front with `first`); on_result(MAV_RESULT, or None
        for no ACK after the retries) runs when it is answered."""
        params = tuple(float(p) for p in params) + (0.0,) * (7 - len(params))
        cmd = _Command(command, params, on_result)
        if first:
            self._queue.appendleft(cmd)
        else:
            self._queue.append(cmd)
        self._service_commands(time.monotonic())

    def clear_queue(self):
        """Drop the queued commands (not the one in flight, whose answer still comes)."""
        self._queue.clear()
        self._home_pending = False  # its request may have been dropped: ask again

    def refusal(self, command, result) -> str:
        if result is None:
            return (f'no COMMAND_ACK for {mav_name("MAV_CMD", command)} after '
                    f'{1 + self.config.command_retries} tries')
        return f'{mav_name("MAV_CMD", command)} refused: {mav_name("MAV_RESULT", result)}'

    def _service_commands(self, now):
        if self.state != 'ok' or self._conn is None:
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
            self._log.warning(f'{self.name}: {self.refusal(cmd.command, None)}')
            cmd.on_result(None)
            self._service_commands(now)
            return
        # confirmation = 0 on the first try, then counts the resends (MAVLink command protocol).
        self._send(self._conn.mav.command_long_send, self.sysid, self.compid, cmd.command,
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
        self._log.debug(f'{self.name}: {mav_name("MAV_CMD", cmd.command)} -> '
                        f'{mav_name("MAV_RESULT", msg.result)}')
        cmd.on_result(msg.result)
        self._service_commands(now)
