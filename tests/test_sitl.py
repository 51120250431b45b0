"""The MAVLink adapter (agent.autopilot) against daa-sitl (world.sitl): JSBSim under ArduPlane's GUIDED subset.

One process, one thread: the simulated aircraft is stepped inside the adapter's waits, and the
adapter's clock is the simulation's, so link timeouts are in simulated seconds and nothing
depends on the machine's speed.
"""
from __future__ import annotations

import math

import pymap3d
import pytest

from agent.autopilot import GUIDED, LINK_TIMEOUT_S, AutopilotLink, Origin
from bus_schemas.units import FT, KT
from tests.dist_util import free_port
from world.sitl.mavlink_server import MODE_AUTO, GuidedEndpoint, mav
from world.sitl.vehicle import FixedWingSim

ORIGIN = Origin(47.0, 8.0, 8000 * FT)
STEP_S = 0.05


class Rig:
    def __init__(self, heading_deg=0.0, speed_kt=120.0, turn_loop="adaptive", **vehicle):
        port = free_port(udp=True)
        self.v = FixedWingSim(ORIGIN.lat_deg, ORIGIN.lon_deg, ORIGIN.alt_m, math.radians(heading_deg), speed_kt * KT,
                              **vehicle)
        self.ap = AutopilotLink(f"udpin:127.0.0.1:{port}", ORIGIN, clock=lambda: self.v.t, turn_loop=turn_loop)
        self.ep = GuidedEndpoint(f"udpout:127.0.0.1:{port}", self.v, system_id=2)

    def step(self):
        self.v.step(STEP_S)
        self.ep.service(self.v.t)

    def fly(self, seconds):
        t_end = self.v.t + seconds
        while self.v.t < t_end - 1e-9:
            self.step()
            self.ap.poll()

    def close(self):
        self.ap.close()
        self.ep.close()


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.close()


# roll-in overshoot of the turn rate over a / V: the earlier loop slews its bank (5 % measured); ArduPlane's
# ramps in at RLL2SRV_TCONST and overshoots (8 % measured here; the real one's roll passed its limit by 4-5 deg)
OVERSHOOT = {"rate": 1.05, "arduplane": 1.12}


@pytest.mark.parametrize("loop", OVERSHOOT)
def test_vehicle_turns_no_faster_than_its_acceleration_limit_and_holds_altitude_and_speed(loop):
    v = FixedWingSim(47.0, 8.0, 8000 * FT, 0.0, 130 * KT, loop=loop)
    v.step(5.0)
    for rate_deg in (2.0, 1.0, 0.5):
        target = v.course + math.radians(60.0)
        v.set_course(target, v.groundspeed * math.radians(rate_deg))
        rates, prev = [], v.course
        for _ in range(int(60 / rate_deg) + 30):
            v.step(1.0)
            rates.append(math.degrees(math.remainder(v.course - prev, 2 * math.pi)))
            prev = v.course
        assert max(rates) <= OVERSHOOT[loop] * rate_deg  # the turn rate stays near a / V (roll-in transient)
        assert max(rates) >= 0.97 * rate_deg  # and reaches it
        assert abs(math.degrees(math.remainder(v.course - target, 2 * math.pi))) < 0.5
        assert abs(v.alt_m - 8000 * FT) < 5.0
        assert abs(v.airspeed - 130 * KT) < 0.5 * KT


def test_guided_handshake_acks_and_refusals(rig):
    assert rig.ap.connect(10, rig.step)
    assert rig.ap.mode == MODE_AUTO
    tgt = rig.ap.target
    # a heading command outside GUIDED fails, as on ArduPlane
    rig.ap.link.mav.command_int_send(*tgt, mav.MAV_FRAME_GLOBAL, mav.MAV_CMD_GUIDED_CHANGE_HEADING, 0, 0,
                                     0, 90.0, 2.0, 0, 0, 0, 0.0)
    assert rig.ap._wait(lambda: mav.MAV_CMD_GUIDED_CHANGE_HEADING in rig.ap.acks, 3, rig.step)
    assert rig.ap.acks[mav.MAV_CMD_GUIDED_CHANGE_HEADING] == mav.MAV_RESULT_FAILED
    assert rig.ap.set_guided(3, rig.step)
    assert rig.ap.mode == GUIDED and rig.ep.mode == GUIDED
    # a bad heading is denied; a command it does not implement is answered UNSUPPORTED
    rig.ap.acks.clear()
    rig.ap.link.mav.command_int_send(*tgt, mav.MAV_FRAME_GLOBAL, mav.MAV_CMD_GUIDED_CHANGE_HEADING, 0, 0,
                                     0, 360.0, 2.0, 0, 0, 0, 0.0)
    rig.ap.link.mav.command_long_send(*tgt, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 100)
    assert rig.ap._wait(lambda: len(rig.ap.acks) == 2, 3, rig.step)
    assert rig.ap.acks == {mav.MAV_CMD_GUIDED_CHANGE_HEADING: mav.MAV_RESULT_DENIED,
                           mav.MAV_CMD_NAV_TAKEOFF: mav.MAV_RESULT_UNSUPPORTED}
    # an unknown mode is denied and the mode stays GUIDED
    rig.ap.link.mav.command_long_send(*tgt, mav.MAV_CMD_DO_SET_MODE, 0, 1, 99, 0, 0, 0, 0, 0)
    rig.ap.acks.clear()
    assert rig.ap._wait(lambda: mav.MAV_CMD_DO_SET_MODE in rig.ap.acks, 3, rig.step)
    assert rig.ap.acks[mav.MAV_CMD_DO_SET_MODE] == mav.MAV_RESULT_DENIED and rig.ep.mode == GUIDED


def test_adapter_position_agrees_with_the_vehicle_within_a_metre(rig):
    assert rig.ap.connect(10, rig.step)
    errors = []
    for _ in range(20):
        rig.fly(1.0)
        rig.ep._telemetry()  # telemetry of this instant, then read it before the vehicle moves on
        before = rig.ap.fix
        assert rig.ap._wait(lambda: rig.ap.fix is not before, 2)
        e, n, u = pymap3d.geodetic2enu(rig.v.lat_deg, rig.v.lon_deg, rig.v.alt_m, ORIGIN.lat_deg, ORIGIN.lon_deg,
                                        ORIGIN.alt_m)
        f = rig.ap.fix
        errors.append(math.dist((f.x, f.y, f.z), (e, n, u)))
        assert abs(f.speed - rig.v.groundspeed) < 0.02
    assert max(errors) < 1.0
    assert rig.ap.fix.y > 20 * 60.0  # it flew north: the frame is ENU, not NED


# through the adapter, re-commanded every second: 10 % on the earlier loop; on ArduPlane's 18 % (DHC6,
# 120 kt, 0 -> 2 deg/s) and 27 % (+2 -> -1), as the real one's 9 % (0 -> 2) and 23 % (+2 -> -2), facts doc
ADAPTER_OVERSHOOT = {"rate": 1.12, "arduplane": 1.30}


@pytest.mark.parametrize("loop", ADAPTER_OVERSHOOT)
def test_turn_rate_commands_are_flown_at_the_commanded_rate(loop):
    rig = Rig(loop=loop)
    try:
        _flies_the_commanded_rate(rig, ADAPTER_OVERSHOOT[loop])
    finally:
        rig.close()


def _flies_the_commanded_rate(rig, overshoot):
    # hold=True: straight on until the first command (entering GUIDED would start a loiter)
    assert rig.ap.connect(10, rig.step) and rig.ap.wait_fix(5, rig.step) and rig.ap.set_guided(3, rig.step, hold=True)
    for u_deg in (2.0, -1.0):  # left, then right (ENU: positive = counter-clockwise)
        rates, prev = [], rig.ap.fix
        for _ in range(40):
            assert rig.ap.command_turn_rate(math.radians(u_deg))
            rig.fly(1.0)
            f = rig.ap.fix  # telemetry comes at 10 Hz: rates over the fixes' own times
            rates.append(math.degrees(math.remainder(f.sigma - prev.sigma, 2 * math.pi)) / (f.t - prev.t))
            prev = f
        if u_deg == 2.0:  # the roll-in lag from straight flight (README: tau of about 2 s)
            assert rates[0] < 0.3 * u_deg and rates[2] > 0.5 * u_deg, rates[:4]
        steady = rates[12:]
        assert all(abs(r - u_deg) < 0.05 * abs(u_deg) for r in steady), steady
        same_way = [r for r in rates if r * u_deg > 0]
        assert max(abs(r) for r in same_way) <= overshoot * abs(u_deg), rates


def test_link_loss_is_detected_and_recovery_resumes_guidance(rig):
    assert rig.ap.connect(10, rig.step) and rig.ap.set_guided(3, rig.step)
    assert rig.ap.command_turn_rate(0.0)
    rig.ep.silenced = True
    rig.fly(LINK_TIMEOUT_S - 1.0)
    assert rig.ap.link_ok()
    rig.fly(2.0)
    assert not rig.ap.link_ok()
    sent = rig.ap.sent
    assert not rig.ap.command_turn_rate(math.radians(1.0)) and rig.ap.sent == sent  # withheld
    rig.ep.silenced = False
    rig.fly(1.5)
    assert rig.ap.link_ok() and rig.ap.command_turn_rate(math.radians(1.0))


def test_bad_inputs_are_refused():
    with pytest.raises(ValueError, match="airspeed"):
        FixedWingSim(47.0, 8.0, 2000.0, 0.0, -1.0)
    with pytest.raises(ValueError, match="cannot load"):
        FixedWingSim(47.0, 8.0, 2000.0, 0.0, 60.0, model="no-such-aircraft")
    v = FixedWingSim(47.0, 8.0, 2438.4, 0.0, 120 * KT)
    with pytest.raises(ValueError):
        v.set_course(float("nan"), 1.0)
    ap = AutopilotLink(f"udpin:127.0.0.1:{free_port(udp=True)}", ORIGIN)
    try:
        with pytest.raises(ValueError, match="finite"):
            ap.command_turn_rate(float("nan"))
        assert not ap.command_turn_rate(0.01)  # no autopilot yet: nothing sent
    finally:
        ap.close()


def _signed_rig(ep_key, ap_key):
    r = Rig.__new__(Rig)
    port = free_port(udp=True)
    r.v = FixedWingSim(ORIGIN.lat_deg, ORIGIN.lon_deg, ORIGIN.alt_m, 0.0, 120 * KT)
    r.ap = AutopilotLink(f"udpin:127.0.0.1:{port}", ORIGIN, clock=lambda: r.v.t, signing_key=ap_key)
    r.ep = GuidedEndpoint(f"udpout:127.0.0.1:{port}", r.v, system_id=2, signing_key=ep_key)
    return r


def test_signed_link_flies_and_refuses_unsigned_or_wrongly_signed_peers(tmp_path):
    from bus_schemas.security import CredentialsError, read_mavlink_key, write_mavlink_keys

    k2, k3 = (read_mavlink_key(p) for p in write_mavlink_keys(tmp_path, [2, 3]))
    assert len(k2) == 32 and k2 != k3 and (tmp_path / "mavlink-2.key").stat().st_mode & 0o077 == 0
    (tmp_path / "bad.key").write_text("00ff")
    with pytest.raises(CredentialsError, match="bad.key is not a MAVLink signing key"):
        read_mavlink_key(tmp_path / "bad.key")
    # both sides with aircraft 2's key: the GUIDED handshake and a turn work
    r = _signed_rig(k2, k2)
    try:
        assert r.ap.connect(10, r.step) and r.ap.set_guided(3, r.step)
        assert r.ep.mode == GUIDED and r.ap.rejected == 0
    finally:
        r.close()
    # an unsigned peer can listen (signing authenticates, it does not encrypt) but not steer; a peer
    # with another aircraft's key does not even take the vehicle's messages
    for ap_key in (None, k3):
        r = _signed_rig(k2, ap_key)
        try:
            heard = r.ap.connect(3, r.step)
            assert heard == (ap_key is None)
            if ap_key is not None:
                assert r.ap.rejected > 0  # the vehicle's heartbeats, dropped for their signature
            r.ap.target = (2, 1)
            r.ap.link.mav.command_long_send(2, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, GUIDED, 0, 0, 0, 0, 0)
            r.fly(3.0)
            assert r.ep.mode == MODE_AUTO and r.ep.acks == []  # ...and its commands are dropped unanswered
            assert r.ep.bad_packets > 0
        finally:
            r.close()
