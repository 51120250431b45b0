"""daa-sitl against what a real ArduPlane answers in GUIDED (``../shared/docs/arduplane-guided.md``):
the heading loop as ArduPlane's source defines it, every reply of the facts table, the latching of
a heading override, and the adapter's turn-rate tracking (issue 29)."""
from __future__ import annotations

import math

import pytest

from bus_schemas.units import KT
from tests.test_sitl import ORIGIN, Rig
from world.sitl.arduplane import G, GuidedHeading, GuidedParams, bank_limit_rad, roll_rate_demand
from world.sitl.mavlink_server import mav

DT = 0.01


# -- the heading loop, hand-worked ---------------------------------------------------------------
def test_the_guided_heading_pid_is_proportional_and_bounded_by_the_acceleration_limit():
    h = GuidedHeading(GuidedParams())
    # 5000 cd per rad: 10 deg of error -> 8.73 deg of bank, below atan(5 / g) = 27.0 deg
    assert math.degrees(h.bank(math.radians(10.0), 5.0, DT)) == pytest.approx(50.0 * math.radians(10.0), rel=1e-6)
    # 40 deg of error asks 34.9 deg: the limit atan(a / g) holds it at 27.0
    h = GuidedHeading(GuidedParams())
    assert math.degrees(h.bank(math.radians(40.0), 5.0, DT)) == pytest.approx(math.degrees(math.atan(5.0 / G)))
    assert h.limited
    # a large acceleration limit is capped by ROLL_LIMIT_DEG
    assert bank_limit_rad(100.0, GuidedParams()) == pytest.approx(math.radians(45.0))
    assert bank_limit_rad(100.0, GuidedParams(ROLL_LIMIT_DEG=65.0)) == pytest.approx(math.radians(65.0))
    # the roll controller closes the bank error in RLL2SRV_TCONST
    assert roll_rate_demand(math.radians(20.0), math.radians(10.0), GuidedParams()) == pytest.approx(math.radians(20.0))


def test_the_integrator_resets_on_a_new_target_and_does_not_wind_up_when_limited():
    p = GuidedParams(GUIDED_I=2000.0, GUIDED_IMAX=500.0)
    h = GuidedHeading(p)
    for _ in range(100):  # 1 s at 5 deg of error, unlimited: the integrator grows
        h.bank(math.radians(5.0), 5.0, DT)
    assert h.pid.integrator > 100.0
    h.new_target()
    assert h.pid.integrator == 0.0
    for _ in range(100):  # saturated at 0.3 deg of bank: no growth
        h.bank(math.radians(30.0), 0.05, DT)
    assert h.limited and h.pid.integrator <= 2000.0 * math.radians(30.0) * DT + 1e-9


# -- the replies of the facts table --------------------------------------------------------------
@pytest.fixture
def guided():
    r = Rig(speed_kt=25.0 / KT, model="J3Cub")
    assert r.ap.connect(10, r.step) and r.ap.wait_fix(5, r.step)
    yield r
    r.close()


def _cmd_int(r, command, p1=0.0, p2=0.0, p3=0.0, x=0, y=0, z=0.0, frame=mav.MAV_FRAME_GLOBAL):
    r.ap.acks.pop(command, None)
    r.ap.link.mav.command_int_send(*r.ap.target, frame, command, 0, 0, p1, p2, p3, 0, x, y, z)
    assert r.ap._wait(lambda: command in r.ap.acks, 3, r.step), f"no COMMAND_ACK for {command}"
    return r.ap.acks[command]


def _cmd_long(r, command, *params):
    r.ap.acks.pop(command, None)
    p = list(params) + [0.0] * (7 - len(params))
    r.ap.link.mav.command_long_send(*r.ap.target, command, 0, *p)
    assert r.ap._wait(lambda: command in r.ap.acks, 3, r.step), f"no COMMAND_ACK for {command}"
    return r.ap.acks[command]


def test_every_reply_of_the_facts_table(guided):
    r, A = guided, mav
    HEADING, SPEED, ALT = A.MAV_CMD_GUIDED_CHANGE_HEADING, A.MAV_CMD_GUIDED_CHANGE_SPEED, A.MAV_CMD_GUIDED_CHANGE_ALTITUDE
    assert _cmd_int(r, HEADING, 0, 90.0, 3.0) == A.MAV_RESULT_FAILED  # outside GUIDED
    assert r.ap.set_guided(3, r.step)
    for kind in (0, 1):  # course over ground, heading; COMMAND_INT and COMMAND_LONG
        assert _cmd_int(r, HEADING, kind, 90.0, 3.0) == A.MAV_RESULT_ACCEPTED
        assert _cmd_long(r, HEADING, kind, 90.0, 3.0) == A.MAV_RESULT_ACCEPTED
    assert _cmd_int(r, HEADING, 2, 0.0, 0.0) == A.MAV_RESULT_ACCEPTED  # HEADING_TYPE_DEFAULT
    assert _cmd_int(r, HEADING, 0, 400.0, 3.0) == A.MAV_RESULT_DENIED
    assert _cmd_int(r, HEADING, 7, 90.0, 3.0) == A.MAV_RESULT_DENIED  # unknown type
    assert _cmd_int(r, SPEED, 0, 26.0) == A.MAV_RESULT_ACCEPTED
    rel = A.MAV_FRAME_GLOBAL_RELATIVE_ALT
    assert _cmd_int(r, ALT, z=130.0, frame=rel) == A.MAV_RESULT_ACCEPTED
    r.fly(0.1)
    assert r.v.target_alt == pytest.approx(130.0)  # home is at 0 m here: relative = above mean sea level
    for z in (0.0, -20.0):
        assert _cmd_int(r, ALT, z=z, frame=rel) == A.MAV_RESULT_DENIED
    lat, lon = int(ORIGIN.lat_deg * 1e7), int((ORIGIN.lon_deg + 0.01) * 1e7)
    assert _cmd_int(r, A.MAV_CMD_DO_REPOSITION, -1, 1, 0, lat, lon, 0.0, rel) == A.MAV_RESULT_ACCEPTED
    assert _cmd_long(r, A.MAV_CMD_DO_REPOSITION, -1, 1, 0, 0, ORIGIN.lat_deg, ORIGIN.lon_deg, 100.0) == \
        A.MAV_RESULT_UNSUPPORTED
    r.ap.mission_ack = None
    r.ap.link.mav.mission_item_int_send(*r.ap.target, 0, rel, A.MAV_CMD_NAV_WAYPOINT, 2, 1, 0, 0, 0, 0,
                                        lat, lon, 120.0, A.MAV_MISSION_TYPE_MISSION)
    assert r.ap._wait(lambda: r.ap.mission_ack is not None, 3, r.step)
    assert r.ap.mission_ack == A.MAV_MISSION_ACCEPTED
    # SET_POSITION_TARGET_GLOBAL_INT: no ACK; only the altitude is used
    acks = len(r.ep.acks)
    r.ap.link.mav.set_position_target_global_int_send(0, *r.ap.target, rel, 0b110111111000, lat, lon, 150.0,
                                                      0, 0, 0, 0, 0, 0, 0, 0)
    r.fly(0.5)
    assert len(r.ep.acks) == acks and r.v.target_alt == pytest.approx(150.0)
    assert _cmd_int(r, A.MAV_CMD_DO_SET_HOME) == A.MAV_RESULT_UNSUPPORTED  # anything else: answered


def _bearing_deg(r, lat, lon):
    import pymap3d

    az, _, _ = pymap3d.geodetic2aer(lat, lon, r.v.alt_m, r.v.lat_deg, r.v.lon_deg, r.v.alt_m)
    return float(az)


def test_a_heading_override_latches_until_cleared(guided):
    r = guided
    assert r.ap.set_guided(3, r.step)
    _cmd_int(r, mav.MAV_CMD_GUIDED_CHANGE_HEADING, 0, 90.0, 3.0)  # due east
    r.fly(20.0)
    assert math.degrees(r.v.course) % 360 == pytest.approx(90.0, abs=1.0)
    # a guided waypoint 2 km north: accepted, not flown while the override latches
    wp_lat = ORIGIN.lat_deg + 0.02
    r.ap.link.mav.mission_item_int_send(*r.ap.target, 0, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, mav.MAV_CMD_NAV_WAYPOINT,
                                        2, 1, 0, 0, 0, 0, int(wp_lat * 1e7), int(r.v.lon_deg * 1e7), r.v.alt_m,
                                        mav.MAV_MISSION_TYPE_MISSION)
    r.fly(20.0)
    assert r.ap.mission_ack == mav.MAV_MISSION_ACCEPTED
    assert math.degrees(r.v.course) % 360 == pytest.approx(90.0, abs=1.0)
    # HEADING_TYPE_DEFAULT: the waypoint is flown (the aircraft turns toward it, north-west of it now)
    _cmd_int(r, mav.MAV_CMD_GUIDED_CHANGE_HEADING, 2, 0.0, 0.0)
    r.fly(30.0)
    to_wp = _bearing_deg(r, wp_lat, r.v.guided_wp[1])
    assert abs(math.remainder(math.radians(to_wp) - r.v.course, 2 * math.pi)) < math.radians(30.0)
    # a new override latches again; DO_REPOSITION ends it
    _cmd_int(r, mav.MAV_CMD_GUIDED_CHANGE_HEADING, 0, 180.0, 3.0)
    r.fly(1.0)
    assert r.v.overriding
    _cmd_int(r, mav.MAV_CMD_DO_REPOSITION, -1, 1, 0, int(wp_lat * 1e7), int(r.v.lon_deg * 1e7), 0.0,
             mav.MAV_FRAME_GLOBAL_RELATIVE_ALT)
    r.fly(0.1)
    assert not r.v.overriding
    # and a mode change ends it
    _cmd_int(r, mav.MAV_CMD_GUIDED_CHANGE_HEADING, 0, 180.0, 3.0)
    r.fly(0.5)
    assert r.v.overriding
    assert _cmd_long(r, mav.MAV_CMD_DO_SET_MODE, 1, 10) == mav.MAV_RESULT_ACCEPTED  # AUTO
    assert _cmd_long(r, mav.MAV_CMD_DO_SET_MODE, 1, 15) == mav.MAV_RESULT_ACCEPTED  # GUIDED again
    r.fly(0.1)
    assert not r.v.overriding


# -- turn rates: the faithful loop with today's adapter, and the closed loop -----------------------
def _steady_ratios(rig, rates_deg, seconds=40, last=15):
    """Per commanded rate, the course rate over the last ``last`` s of a ``seconds`` segment / command."""
    assert rig.ap.connect(10, rig.step) and rig.ap.wait_fix(5, rig.step) and rig.ap.set_guided(3, rig.step)
    out = {}
    for u in rates_deg:
        courses = []
        for _ in range(seconds):
            assert rig.ap.command_turn_rate(math.radians(u))
            rig.fly(1.0)
            courses.append((rig.ap.fix.t, rig.ap.fix.sigma))
        t0, t1 = courses[-last - 1][0], courses[-1][0]
        turned = sum(math.remainder(b[1] - a[1], 2 * math.pi) for a, b in zip(courses[-last - 1:], courses[-last:]))
        out[u] = math.degrees(turned) / (t1 - t0) / u
    return out


RATES = (2.0, -2.0, 1.0, -1.0, 0.5, -0.5)
AIRFRAMES = {"25 m/s J3Cub": dict(speed_kt=25.0 / KT, model="J3Cub"), "120 kt DHC6": dict(speed_kt=120.0)}


@pytest.mark.parametrize("airframe", AIRFRAMES)
def test_the_faithful_loop_flies_the_open_adapter_at_its_airframes_coordinated_rate(airframe):
    """ArduPlane's loop saturates at atan(a/g) for the adapter's 10 s lead, so the steady ratio is the
    airframe's: our JSBSim airframes turn coordinated (0.98-1.02), where ArduPilot's SITL plane flew
    0.72-0.77 (the facts doc; docs/autopilot.md says why they differ)."""
    rig = Rig(turn_loop="open", **AIRFRAMES[airframe])
    try:
        ratios = _steady_ratios(rig, RATES)
    finally:
        rig.close()
    assert all(0.95 <= r <= 1.05 for r in ratios.values()), ratios


CASES = {
    "arduplane 25 m/s": dict(speed_kt=25.0 / KT, model="J3Cub"),
    "arduplane 120 kt": dict(speed_kt=120.0),
    "rate 25 m/s": dict(speed_kt=25.0 / KT, model="J3Cub", loop="rate"),
    "rate 120 kt": dict(speed_kt=120.0, loop="rate"),
    # an autopilot whose gains fly 65 % of the command (GUIDED_P 1000 cd/rad leaves the bank below its limit)
    "arduplane GUIDED_P=1000 25 m/s": dict(speed_kt=25.0 / KT, model="J3Cub", guided=GuidedParams(GUIDED_P=1000.0)),
}


@pytest.mark.parametrize("case", CASES)
def test_the_closed_loop_tracks_within_10_percent_whatever_the_autopilot(case):
    rig = Rig(turn_loop="adaptive", **CASES[case])
    try:
        ratios = _steady_ratios(rig, RATES)
    finally:
        rig.close()
    assert all(abs(r - 1.0) <= 0.10 for r in ratios.values()), ratios


def test_the_open_adapter_misses_by_a_third_on_the_autopilot_that_under_delivers():
    """The case the closed loop is for: without it, 65 % of the command (the test above can fail)."""
    rig = Rig(turn_loop="open", **CASES["arduplane GUIDED_P=1000 25 m/s"])
    try:
        ratios = _steady_ratios(rig, (2.0, -1.0))
    finally:
        rig.close()
    assert all(r < 0.75 for r in ratios.values()), ratios
