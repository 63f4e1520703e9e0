"""MavlinkVehicle against ArduPilot Copter SITL, and a scripted MAVLink peer for the cases
SITL will not produce on demand (a refused command, a missing ACK, a vehicle that never arms,
an ACK that comes late, a link cut at a chosen moment).

The SITL tests skip, with the reason, when no SITL binary is configured (tests/sitl.py).
Everything listens and connects on 127.0.0.1 only.
"""
import hashlib
import math
import socket
import threading
import time

import pytest
import sitl
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav2

from smog_common.grid import Grid
from smog_drone_sim.geo import enu_to_geodetic, ned_to_enu
from smog_drone_sim.mavlink_vehicle import MavlinkVehicle, VehicleConfig, signing_key_bytes

# SITL instances of one worker at a time (make test's workers: tools/run_tests.sh)
pytestmark = pytest.mark.xdist_group('sitl')

M = mav2
RES = 50.0
KEY = bytes(range(1, 33))
GRID = Grid(resolution=RES)
COPTER_LAND = 9


def arrived(goal):
    return lambda s: (s.arrival is not None and s.arrival.goal == goal) or s.phase == 'failed'


def recording(seen, predicate):
    """predicate, also appending each (phase, armed) it is shown to seen."""
    def check(s):
        seen.append((s.phase, s.armed))
        return predicate(s)
    return check


def assert_arrived_at(state, goal, cell, radius):
    assert state.phase == 'arrived' and state.error == '', state
    x, y = GRID.centre(cell)
    px, py, _ = state.arrival.position
    assert state.arrival.goal == goal
    assert math.hypot(px - x, py - y) <= radius, (state.arrival, (x, y))
    assert GRID.cell_of(px, py) == cell


# ---- a scripted peer ----------------------------------------------------------------------

class FakeCopter:
    """An ArduPilot-looking MAVLink 2 peer on a loopback TCP port.

    Sends HEARTBEAT and GLOBAL_POSITION_INT every 50 ms or sooner, answers HOME_POSITION
    requests, and answers each COMMAND_LONG with rule(msg): a MAV_RESULT, or None for no
    COMMAND_ACK at all; `ack_delay_s` {command: s} holds an ACK back (heartbeats go on). A
    refused arming comes with its STATUSTEXT reason. Accepted commands act, crudely: mode
    changes, arming, NAV_TAKEOFF is at the altitude at once, NAV_LAND (LAND mode) descends
    at `descent_m_s` and disarms on the ground, and a GUIDED position target is reached at
    once. While `silent` is set it neither sends nor hears anything (a cut link).
    """

    HOME = sitl.CMAC[:3]

    def __init__(self, rule, prearm_text='PreArm: Hardware safety switch', ack_delay_s=None,
                 descent_m_s=4.0):
        self.rule, self.prearm_text = rule, prearm_text
        self.ack_delay_s, self.descent_m_s = ack_delay_s or {}, descent_m_s
        self.commands = []  # (command, confirmation) of every COMMAND_LONG received
        self.mode, self.armed, self.disarms = 0, False, 0
        self.lat, self.lon = round(self.HOME[0] * 1e7), round(self.HOME[1] * 1e7)
        self.rel_alt = 0.0
        self.silent = threading.Event()
        self._due = []  # (time, COMMAND_LONG, result) of ACKs held back
        self.server = socket.create_server(('127.0.0.1', 0))
        self.server.settimeout(0.1)
        self.url = f'tcp:127.0.0.1:{self.server.getsockname()[1]}'
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def close(self):
        self._stop.set()
        self._thread.join(5)
        self.server.close()

    def count(self, command):
        return sum(1 for c, _ in self.commands if c == command)

    def _run(self):
        while not self._stop.is_set():
            try:
                conn, _ = self.server.accept()
            except TimeoutError:
                continue
            with conn:
                self._serve(conn)

    def _serve(self, conn):
        conn.settimeout(0.05)
        out = conn.makefile('wb', buffering=0)
        mav = M.MAVLink(out, srcSystem=1, srcComponent=1)
        mav.robust_parsing = True
        last = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            if self.mode == COPTER_LAND and self.armed:
                self.rel_alt = max(0.0, self.rel_alt - self.descent_m_s * (now - last))
                if self.rel_alt == 0.0:
                    self.armed, self.disarms = False, self.disarms + 1
            last = now
            try:
                data = self._exchange(conn, mav, now)
            except TimeoutError:
                continue
            except OSError:  # the bridge hung up
                return
            if not data:
                return
            for msg in mav.parse_buffer(data) or []:
                if not self.silent.is_set():
                    self._hear(mav, msg, now)

    def _exchange(self, conn, mav, now) -> bytes:
        for item in [d for d in self._due if d[0] <= now]:
            self._due.remove(item)
            self._ack(mav, *item[1:])
        if not self.silent.is_set():
            flags = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | \
                (M.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
            mav.heartbeat_send(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, flags,
                               self.mode, M.MAV_STATE_STANDBY)
            mav.global_position_int_send(0, self.lat, self.lon,
                                         round((self.HOME[2] + self.rel_alt) * 1e3),
                                         round(self.rel_alt * 1e3), 0, 0, 0, 0)
        return conn.recv(4096)

    def _hear(self, mav, msg, now):
        kind = msg.get_type()
        if kind == 'SET_POSITION_TARGET_GLOBAL_INT' and self.mode == 4 and self.armed:
            self.lat, self.lon, self.rel_alt = msg.lat_int, msg.lon_int, msg.alt
        if kind != 'COMMAND_LONG':
            return
        self.commands.append((msg.command, msg.confirmation))
        result = self.rule(msg)
        if result is not None:
            self._due.append((now + self.ack_delay_s.get(msg.command, 0.0), msg, result))

    def _ack(self, mav, msg, result):
        if msg.command == M.MAV_CMD_COMPONENT_ARM_DISARM and result != M.MAV_RESULT_ACCEPTED:
            mav.statustext_send(M.MAV_SEVERITY_CRITICAL, self.prearm_text.encode())
        mav.command_ack_send(msg.command, result, 0, 0, msg.get_srcSystem(),
                             msg.get_srcComponent())
        if result != M.MAV_RESULT_ACCEPTED:
            return
        if msg.command == M.MAV_CMD_DO_SET_MODE:
            self.mode = int(msg.param2)
        elif msg.command == M.MAV_CMD_COMPONENT_ARM_DISARM:
            self.armed = msg.param1 == 1
        elif msg.command == M.MAV_CMD_NAV_TAKEOFF and self.armed:
            self.rel_alt = msg.param7
        elif msg.command == M.MAV_CMD_NAV_LAND:
            self.mode = COPTER_LAND
        elif msg.command == M.MAV_CMD_REQUEST_MESSAGE and \
                int(msg.param1) == M.MAVLINK_MSG_ID_HOME_POSITION:
            mav.home_position_send(round(self.HOME[0] * 1e7), round(self.HOME[1] * 1e7),
                                   round(self.HOME[2] * 1e3), 0, 0, 0, [1, 0, 0, 0], 0, 0, 0)


@pytest.fixture
def fake():
    peers = []

    def make(rule, **kw):
        peers.append(FakeCopter(rule, **kw))
        return peers[-1]
    yield make
    for p in peers:
        p.close()


def fast(url, **kw):
    return VehicleConfig(url=url, **{'command_timeout_s': 0.3, 'command_retries': 2, **kw})


def fly_to(v, cell, timeout_s=5.0):
    g = v.goto(*GRID.centre(cell))
    s = v.wait_for(arrived(g), timeout_s)
    assert_arrived_at(s, g, cell, v.config.arrival_radius_m)
    return s


def test_refused_command_is_an_error_naming_the_result(fake):
    peer = fake(lambda m: M.MAV_RESULT_DENIED if m.command == M.MAV_CMD_SET_MESSAGE_INTERVAL
                else M.MAV_RESULT_ACCEPTED)
    with MavlinkVehicle(fast(peer.url)) as v:
        s = v.wait_for(lambda s: s.phase == 'failed', 5)
    assert s.error == 'MAV_CMD_SET_MESSAGE_INTERVAL refused: MAV_RESULT_DENIED'
    assert s.link == 'ok' and s.mode == 'STABILIZE'
    # A refusal is an answer: not resent.
    assert peer.count(M.MAV_CMD_SET_MESSAGE_INTERVAL) == 1


def test_missing_ack_is_resent_then_an_error(fake):
    peer = fake(lambda m: None)
    with MavlinkVehicle(fast(peer.url)) as v:
        s = v.wait_for(lambda s: s.phase == 'failed', 5)
    assert s.error == 'no COMMAND_ACK for MAV_CMD_SET_MESSAGE_INTERVAL after 3 tries'
    tries = [conf for cmd, conf in peer.commands if cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL]
    assert tries == [0, 1, 2]  # the confirmation field counts the resends


def test_vehicle_that_never_arms(fake):
    peer = fake(lambda m: M.MAV_RESULT_FAILED if m.command == M.MAV_CMD_COMPONENT_ARM_DISARM
                else M.MAV_RESULT_ACCEPTED)
    cfg = fast(peer.url, arm_retry_s=0.2, arm_timeout_s=1.5)
    with MavlinkVehicle(cfg) as v:
        goal = v.goto(*GRID.centre(0))
        s = v.wait_for(lambda s: s.phase == 'failed', 10)
    assert s.goal == goal and not s.armed and s.mode == 'GUIDED'
    assert s.error.startswith('not armed after 1.5 s')
    assert s.error.endswith('last: PreArm: Hardware safety switch)')
    arms = peer.count(M.MAV_CMD_COMPONENT_ARM_DISARM)
    assert arms >= 3 and len(s.arm_refusals) == arms
    assert set(s.arm_refusals) == {'MAV_RESULT_FAILED'}
    assert s.prearm_texts == ('PreArm: Hardware safety switch',)
    # Each try sets GUIDED first, and nothing is sent after a refusal that needs an arming.
    assert peer.count(M.MAV_CMD_DO_SET_MODE) >= arms
    assert peer.count(M.MAV_CMD_NAV_TAKEOFF) == 0


def test_link_never_seen_and_bad_config():
    with socket.create_server(('127.0.0.1', 0)) as silent:
        url = f'tcp:127.0.0.1:{silent.getsockname()[1]}'
        with MavlinkVehicle(VehicleConfig(url=url)) as v:
            time.sleep(0.3)
            s = v.state
    assert s.link == 'never' and s.phase == 'connecting' and s.seconds_since_heartbeat == math.inf
    assert math.isnan(s.battery_voltage) and all(math.isnan(c) for c in s.position)
    with pytest.raises(ValueError, match='link_policy'):
        VehicleConfig(link_policy='hover')


def test_signing_keys():
    assert signing_key_bytes(KEY) == KEY
    assert signing_key_bytes(bytearray(KEY)) == KEY
    assert signing_key_bytes(KEY.hex()) == KEY
    assert signing_key_bytes(KEY.hex().upper()) == KEY
    # Anything but exactly 64 hex digits is a passphrase.
    for phrase in ('not the key', KEY.hex()[:63], KEY.hex() + '0', 'g' * 64, ' ' + KEY.hex()[1:],
                   'clé secrète'):
        assert signing_key_bytes(phrase) == hashlib.sha256(phrase.encode('utf-8')).digest()
    for bad, got in ((b'short', '5 bytes'), (KEY + b'!', '33 bytes'), (32, 'int'),
                     (None, 'NoneType')):
        with pytest.raises(ValueError, match=f'32 bytes, 64 hex digits or a passphrase.*got {got}'):
            signing_key_bytes(bad)
    with pytest.raises(ValueError, match='got 5 bytes'):  # at once, not on the I/O thread
        VehicleConfig(signing_key=b'short')


@pytest.mark.parametrize('land_result', [M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_DENIED],
                         ids=['accepted', 'denied'])
def test_goto_before_the_land_ack_takes_control_back(fake, land_result):
    """The NAV_LAND ACK comes after a goto replaced the land: ignored, accepted or not; the
    vehicle, still high, is put back in GUIDED and flies on."""
    peer = fake(lambda m: land_result if m.command == M.MAV_CMD_NAV_LAND
                else M.MAV_RESULT_ACCEPTED, ack_delay_s={M.MAV_CMD_NAV_LAND: 0.5})
    with MavlinkVehicle(fast(peer.url, command_timeout_s=1.0)) as v:
        fly_to(v, 1)
        v.land()
        v.wait_for(lambda s: s.phase == 'landing', 2)
        deadline = time.monotonic() + 2
        while peer.count(M.MAV_CMD_NAV_LAND) == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        g2 = v.goto(*GRID.centre(2))
        s = v.wait_for(arrived(g2), 5)
    assert_arrived_at(s, g2, 2, v.config.arrival_radius_m)
    assert peer.count(M.MAV_CMD_NAV_LAND) == 1 and peer.disarms == 0
    # GUIDED once before the takeoff, once more after the NAV_LAND's answer; one takeoff.
    assert peer.count(M.MAV_CMD_DO_SET_MODE) == 2 and peer.count(M.MAV_CMD_NAV_TAKEOFF) == 1


def test_goto_low_in_a_landing_lands_then_takes_off(fake):
    peer = fake(lambda m: M.MAV_RESULT_ACCEPTED)
    with MavlinkVehicle(fast(peer.url)) as v:
        fly_to(v, 1)
        v.land()
        v.wait_for(lambda s: s.phase == 'landing' and s.altitude_m < 4.0, 5)
        seen = []
        g2 = v.goto(*GRID.centre(2))
        s = v.wait_for(recording(seen, arrived(g2)), 10)
    assert_arrived_at(s, g2, 2, v.config.arrival_radius_m)
    # The vehicle's side proves the order: it disarmed on the ground, then took off again.
    # (Sampled states can miss the brief preflight phase on a loaded machine.)
    assert peer.disarms == 1 and peer.count(M.MAV_CMD_NAV_TAKEOFF) == 2
    assert seen[0][0] == 'landing'


@pytest.mark.parametrize('policy', ['resume', 'land'])
def test_every_link_return_is_counted(fake, policy):
    peer = fake(lambda m: M.MAV_RESULT_ACCEPTED)
    with MavlinkVehicle(fast(peer.url, heartbeat_timeout_s=0.3, link_policy=policy)) as v:
        g1 = fly_to(v, 1).goal
        for n in (1, 2):
            peer.silent.set()
            lost = v.wait_for(lambda s: s.link == 'lost', 2)
            peer.silent.clear()
            back = v.wait_for(lambda s: s.link == 'ok', 2)
            assert (lost.recoveries, back.recoveries, back.link_losses) == (n - 1, n, n)
            assert back.recovery == policy
        want = 'landed' if policy == 'land' else 'arrived'
        s = v.wait_for(lambda s: s.phase in (want, 'failed'), 5)
    assert s.phase == want and s.recoveries == 2 and s.error == ''
    assert (s.goal == g1) == (policy == 'resume')


# ---- ArduPilot SITL ---------------------------------------------------------------------

@pytest.fixture
def sitls():
    """start(count, homes=None, speedup=10) -> [Sitl]; all killed at teardown."""
    started = []

    def start(count=1, homes=None, speedup=10.0):
        homes = homes or [sitl.CMAC] * count
        for instance, home in zip(sitl.free_instances(count), homes):
            started.append(sitl.Sitl(instance, home=home, speedup=speedup))
            started[-1].start()
        return started[-count:]
    sitl.require_binary()
    yield start
    for s in started:
        s.stop()


def test_arming_waits_for_a_position_then_flies_two_cells(sitls):
    (sim,) = sitls()
    cfg = VehicleConfig(url=sim.url(), heartbeat_timeout_s=1.0)
    with MavlinkVehicle(cfg, name='d0') as v:
        # Asked at once after boot: the vehicle refuses to arm until its EKF has a position.
        g1 = v.goto(*GRID.centre(1))
        s = v.wait_for(arrived(g1), 40)
        assert_arrived_at(s, g1, 1, cfg.arrival_radius_m)
        assert len(s.arm_refusals) >= 1
        assert any('Need Position Estimate' in t or 'waiting for home' in t
                   for t in s.prearm_texts), s.prearm_texts
        assert s.mode == 'GUIDED' and s.armed and s.link == 'ok'
        assert s.seconds_since_heartbeat < 1.0 and s.battery_voltage > 10.0
        assert 0.0 < s.battery_remaining <= 1.0
        assert abs(s.altitude_m - cfg.altitude_m) <= cfg.arrival_radius_m
        # First leg: from home (the centre of cell 0) to cell 1, after the climb.
        assert s.arrival.leg_m == pytest.approx(RES, abs=5.0)
        g2 = v.goto(*GRID.centre(12))
        s = v.wait_for(arrived(g2), 20)
        assert_arrived_at(s, g2, 12, cfg.arrival_radius_m)
        assert s.arrival.leg_m == pytest.approx(math.hypot(RES, RES), abs=5.0)
        v.land()
        s = v.wait_for(lambda s: s.phase in ('landed', 'failed'), 30)
    assert s.phase == 'landed' and not s.armed and s.error == ''
    assert s.altitude_m < 0.5 and GRID.cell_of(*s.position[:2]) == 12


def _fly_then_cut(sim, v, hold_s):
    """Arrive at cell 1, head for cell 2 and freeze SITL on the way for hold_s."""
    g1 = v.goto(*GRID.centre(1))
    assert_arrived_at(v.wait_for(arrived(g1), 40), g1, 1, v.config.arrival_radius_m)
    g2 = v.goto(*GRID.centre(2))
    v.wait_for(lambda s: s.phase == 'flying' and s.position[0] > 90.0, 10)
    sim.pause()
    try:
        lost = v.wait_for(lambda s: s.link == 'lost', hold_s + 2.0)
        time.sleep(max(0.0, hold_s - lost.seconds_since_heartbeat))
    finally:
        sim.resume()
    assert lost.seconds_since_heartbeat >= v.config.heartbeat_timeout_s
    assert lost.link_losses == 1 and lost.recoveries == 0 and lost.recovery == ''
    return g2, lost


def test_link_cut_then_resume(sitls):
    (sim,) = sitls()
    cfg = VehicleConfig(url=sim.url(), heartbeat_timeout_s=1.0, link_policy='resume')
    with MavlinkVehicle(cfg) as v:
        g2, lost = _fly_then_cut(sim, v, 2.0)
        s = v.wait_for(lambda s: s.link == 'ok', 5)
        assert (s.recovery, s.recoveries, s.link_losses) == ('resume', 1, 1)
        s = v.wait_for(arrived(g2), 20)
    assert_arrived_at(s, g2, 2, cfg.arrival_radius_m)


def test_link_cut_then_land(sitls):
    (sim,) = sitls()
    cfg = VehicleConfig(url=sim.url(), heartbeat_timeout_s=1.0, link_policy='land')
    with MavlinkVehicle(cfg) as v:
        g2, lost = _fly_then_cut(sim, v, 2.0)
        s = v.wait_for(lambda s: s.link == 'ok', 5)
        assert (s.recovery, s.recoveries) == ('land', 1) and s.goal > g2  # the policy's land goal
        s = v.wait_for(lambda s: s.phase in ('landed', 'failed'), 30)
    assert s.phase == 'landed' and not s.armed
    assert s.arrival.goal != g2
    # Down short of cell 2's centre, near where the link came back (it brakes, descends).
    assert GRID.cell_of(*s.position[:2]) in (1, 2)
    assert s.position[0] < GRID.centre(2)[0] - cfg.arrival_radius_m


def test_goto_while_landing(sitls):
    """High in a landing, a goto puts the vehicle back in GUIDED and flies on; near the
    ground the landing ends and the vehicle takes off again."""
    (sim,) = sitls()
    cfg = VehicleConfig(url=sim.url(), heartbeat_timeout_s=1.0)
    with MavlinkVehicle(cfg) as v:
        g1 = v.goto(*GRID.centre(1))
        assert_arrived_at(v.wait_for(arrived(g1), 40), g1, 1, cfg.arrival_radius_m)
        v.land()
        v.wait_for(lambda s: s.phase == 'landing' and s.altitude_m < cfg.altitude_m - 1.0, 10)
        seen = []
        g2 = v.goto(*GRID.centre(2))
        s = v.wait_for(recording(seen, arrived(g2)), 30)
        assert_arrived_at(s, g2, 2, cfg.arrival_radius_m)
        assert all(armed for _, armed in seen) and 'preflight' not in {p for p, _ in seen}
        v.land()
        v.wait_for(lambda s: s.phase == 'landing' and s.altitude_m < 0.3 * cfg.altitude_m, 30)
        seen = []
        g3 = v.goto(*GRID.centre(1))
        s = v.wait_for(recording(seen, arrived(g3)), 40)
    assert_arrived_at(s, g3, 1, cfg.arrival_radius_m)
    assert not all(armed for _, armed in seen) and 'takeoff' in {p for p, _ in seen}


def _probe(sim, serial, key, command, params, reply='COMMAND_ACK'):
    """Send one COMMAND_LONG (signed with key, or unsigned) to a SITL serial port; the
    `reply` message that comes back, or None."""
    conn = mavutil.mavlink_connection(sim.url(serial), source_system=246, source_component=191,
                                      retries=0)
    try:
        conn.auto_mavlink_version(bytes([253]))
        if key is not None:
            conn.setup_signing(key, sign_outgoing=True)
        conn.mav.command_long_send(sim.sysid, 1, command, 0, *params)
        return conn.recv_match(type=reply, blocking=True, timeout=1.5)
    finally:
        conn.close()


def test_signing_on_serial1(sitls):
    (sim,) = sitls()
    alt_hold = (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 2, 0, 0, 0, 0, 0)
    version = (M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
    # Install the key over SERIAL0, which ArduPilot never requires to be signed (SITL
    # opens SERIAL1 and SERIAL2 only once a client is on SERIAL0).
    installer = MavlinkVehicle(VehicleConfig(url=sim.url(0), signing_key=KEY,
                                             install_signing_key=True), name='installer')
    with installer:
        installer.wait_for(lambda s: s.link == 'ok' and s.mode == 'STABILIZE', 10)
        time.sleep(0.5)
        # The probe itself works: signed with the key, a command on SERIAL1 is answered.
        assert _probe(sim, 1, KEY, M.MAV_CMD_REQUEST_MESSAGE, version).result == \
            M.MAV_RESULT_ACCEPTED
        assert _probe(sim, 1, None, M.MAV_CMD_DO_SET_MODE, alt_hold) is None
        assert _probe(sim, 1, KEY[::-1], M.MAV_CMD_DO_SET_MODE, alt_hold) is None
        assert _probe(sim, 2, KEY[::-1], M.MAV_CMD_DO_SET_MODE, alt_hold) is None
        # No effect either: the vehicle is still in STABILIZE.
        time.sleep(0.3)
        assert installer.state.mode == 'STABILIZE'
        # A wrongly keyed bridge drops everything the vehicle signs: it never hears it.
        with MavlinkVehicle(VehicleConfig(url=sim.url(2), signing_key='not the key')) as wrong:
            time.sleep(1.0)
            assert wrong.state.link == 'never'
        # The rightly keyed bridge on SERIAL1 (the key as 64 hex digits, the way the node's
        # parameter gives it) has its commands accepted, and flies.
        with MavlinkVehicle(VehicleConfig(url=sim.url(1), signing_key=KEY.hex())) as v:
            g = v.goto(*GRID.centre(0))
            s = v.wait_for(arrived(g), 40)
        assert_arrived_at(s, g, 0, VehicleConfig.arrival_radius_m)
        assert installer.state.mode == 'GUIDED' and installer.state.armed


def test_speedup_1_short_flight(sitls):
    (sim,) = sitls(speedup=1.0)
    cfg = VehicleConfig(url=sim.url(), altitude_m=5.0)  # default timeouts: real time
    with MavlinkVehicle(cfg) as v:
        g = v.goto(*GRID.centre(1))
        s = v.wait_for(arrived(g), 100)
    assert_arrived_at(s, g, 1, cfg.arrival_radius_m)
    assert s.arrival.leg_m == pytest.approx(RES, abs=5.0)


def test_two_vehicles_with_distinct_homes_share_one_map(sitls):
    home0 = sitl.CMAC
    # Vehicle 1 starts 130 m east and 70 m north of vehicle 0, i.e. at map (155, 95).
    home1 = enu_to_geodetic(home0[:3], 130.0, 70.0, 0.0) + (0.0,)
    origin = enu_to_geodetic(home0[:3], -RES / 2, -RES / 2, 0.0)
    sims = sitls(2, homes=[home0, home1])
    cells = (11, 24)  # (75, 75) and (225, 125)
    vehicles = [MavlinkVehicle(VehicleConfig(url=s.url(), map_origin=origin), name=f'd{i}')
                for i, s in enumerate(sims)]
    try:
        for v in vehicles:
            v.start()
        for v, start in zip(vehicles, ((25.0, 25.0), (155.0, 95.0))):
            s = v.wait_for(lambda s: not math.isnan(s.position[0]), 20)
            # Before take-off each vehicle is placed at its own home on the shared map.
            assert math.dist(s.position[:2], start) < 1.0, (s.position, start)
        goals = [v.goto(*GRID.centre(c)) for v, c in zip(vehicles, cells)]
        states = [v.wait_for(arrived(g), 40) for v, g in zip(vehicles, goals)]
        # Independently of the bridge's frames: vehicle 1's own LOCAL_POSITION_NED, relative
        # to its EKF origin (its home), asked for on its SERIAL1.
        local = _probe(sims[1], 1, None, M.MAV_CMD_REQUEST_MESSAGE,
                       (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 0, 0, 0, 0, 0, 0),
                       reply='LOCAL_POSITION_NED')
    finally:
        for v in vehicles:
            v.close()
    for s, g, c in zip(states, goals, cells):
        assert_arrived_at(s, g, c, VehicleConfig.arrival_radius_m)
        assert s.map_origin == pytest.approx(origin)
    e, n, _ = ned_to_enu(local.x, local.y, local.z)
    assert math.dist((e, n), (225.0 - 155.0, 125.0 - 95.0)) <= VehicleConfig.arrival_radius_m
