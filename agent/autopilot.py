"""The MAVLink adapter: an agent flies an autopilot in GUIDED mode (ArduPlane's interface).

Written to ArduPlane's documented GUIDED interface (``GCS_Mavlink.cpp``,
``handle_command_int_guided_slew_commands``; ``mode_guided.cpp``), MAVLink 2, so that pointing it
at ArduPlane SITL (``sim_vehicle.py -v ArduPlane --out udp:HOST:14550``) is a matter of an
address; tested here against ``daa-sitl`` (``world.sitl``), which speaks the same subset.

* ``connect()``: wait for the autopilot's HEARTBEAT; ``set_guided()``: MAV_CMD_DO_SET_MODE with
  custom mode 15 (GUIDED), then both the COMMAND_ACK (ACCEPTED) and a heartbeat in GUIDED.
* Own state from telemetry: GLOBAL_POSITION_INT -> local ENU around the run's origin with
  ``pymap3d.geodetic2enu`` (no hand-written geodesy); course and ground speed from its NED velocity,
  rotated into the origin's frame (``enu2uvw`` / ``uvw2enu``).
* Guidance. The logic decides a turn rate u (rad/s, positive = left, ENU). ArduPlane has no turn-
  rate command; it has a heading target and a centripetal acceleration limit a, flown with a bank
  of at most atan(a / g), i.e. a turn rate of at most a / V. So u becomes: target course = current
  course turned by u x ``LOOKAHEAD_S`` in u's direction, with a = V |u|. The target stays
  ``LOOKAHEAD_S`` x |u| ahead, so the autopilot turns at its limit, |u|. Below the smallest rate
  ArduPlane's acceleration floor allows (0.05 m/s^2, about 0.05 deg/s at 120 kt), and for u = 0,
  the present course is held with a = V ``HOLD_RATE``. Lag: the roll-in, about 2.5 s to the 12 deg bank of 2 deg/s at 120 kt on
  ``daa-sitl`` (bank slewed at 5 deg/s), plus the link's latency.
* Link supervision: no heartbeat for ``LINK_TIMEOUT_S`` -> ``link_ok`` is False and guidance is
  withheld (``command_turn_rate`` returns False), until heartbeats come back; the caller records
  ``autopilot_lost`` / ``autopilot_back``.
"""
from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink is imported: MAVLink 2 framing

import pymap3d  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from bus_schemas.vocabulary import MAX_TURN_RATE_RAD  # noqa: E402

mav = mavutil.mavlink

LINK_TIMEOUT_S = 3.0  # no heartbeat for this long: the autopilot is lost (issue 13)
LOOKAHEAD_S = 10.0  # s of turn at the commanded rate between the course and the heading target (ours)
HOLD_RATE = MAX_TURN_RATE_RAD  # rad/s: acceleration limit used to hold a course (u = 0): the aircraft's limit
MIN_ACCEL_LIMIT = 0.05  # m/s^2: ArduPlane floors the acceleration limit at this (GCS_Mavlink.cpp)
GUIDED = 15  # ArduPlane custom mode number (ArduPlane/mode.h)
ACK_TIMEOUT_S = 3.0


@dataclass(frozen=True)
class Origin:
    """The run's local ENU origin: geodetic latitude, longitude (deg) and altitude (m, WGS-84)."""

    lat_deg: float
    lon_deg: float
    alt_m: float


@dataclass(frozen=True)
class OwnFix:
    """The aircraft's state from its autopilot, in the run's ENU frame (m, m/s, rad CCW from east)."""

    t: float  # local monotonic time of the message (s)
    x: float
    y: float
    z: float
    sigma: float  # course over ground, ENU
    speed: float  # ground speed


class AutopilotLink:
    """One autopilot over MAVLink; single-threaded: call ``poll()`` regularly."""

    def __init__(self, url: str, origin: Origin, *, source_system: int = 255, clock=time.monotonic,
                 signing_key: bytes | None = None):
        """``signing_key``: MAVLink 2 signing (32 bytes, shared with the autopilot): everything sent is
        signed, and anything received unsigned or signed with another key is dropped (counted in
        ``rejected``), so a third party on the link can neither steer nor spoof the aircraft."""
        self.origin, self.clock = origin, clock
        self.link = mavutil.mavlink_connection(url, source_system=source_system, source_component=190,
                                               dialect="ardupilotmega")
        if signing_key is not None:
            self.link.setup_signing(signing_key, sign_outgoing=True)
        self.target: tuple[int, int] | None = None
        self.mode: int | None = None
        self.last_heartbeat: float | None = None
        self.fix: OwnFix | None = None
        self.acks: dict[int, int] = {}  # last result per command
        self.sent = 0
        self._next_hb = 0.0

    # -- receiving -----------------------------------------------------------------------------
    def poll(self) -> None:
        now = self.clock()
        if now >= self._next_hb:  # a GCS heartbeat: an autopilot that listens learns our address from it
            self._next_hb = now + 1.0
            self.link.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE)
        while True:
            m = self.link.recv_match(blocking=False)
            if m is None:
                return
            self._handle(m)

    def _handle(self, m) -> None:
        kind = m.get_type()
        if kind == "HEARTBEAT":
            if m.type == mav.MAV_TYPE_GCS:
                return
            self.target = (m.get_srcSystem(), m.get_srcComponent())
            self.mode = int(m.custom_mode)
            self.last_heartbeat = self.clock()
        elif kind == "GLOBAL_POSITION_INT":
            lat, lon = m.lat * 1e-7, m.lon * 1e-7
            o = self.origin
            e, n, u = pymap3d.geodetic2enu(lat, lon, m.alt * 1e-3, o.lat_deg, o.lon_deg, o.alt_m)
            # the velocity is north/east at the aircraft; the run's frame is north/east at the origin
            # (they differ by the meridians' convergence, 0.17 deg at 18 km east of 47 deg N)
            ve, vn, _ = pymap3d.uvw2enu(*pymap3d.enu2uvw(m.vy * 0.01, m.vx * 0.01, 0.0, lat, lon),
                                        o.lat_deg, o.lon_deg)
            self.fix = OwnFix(self.clock(), float(e), float(n), float(u), math.atan2(vn, ve), math.hypot(vn, ve))
        elif kind == "COMMAND_ACK":
            self.acks[int(m.command)] = int(m.result)

    @property
    def rejected(self) -> int:
        """Messages dropped for a missing or bad signature (0 without signing)."""
        sg = self.link.mav.signing
        return int(sg.reject_count + sg.badsig_count) if sg.secret_key is not None else 0

    def link_ok(self) -> bool:
        return self.last_heartbeat is not None and self.clock() - self.last_heartbeat <= LINK_TIMEOUT_S

    def _wait(self, done, timeout_s: float, step=None) -> bool:
        t_end = self.clock() + timeout_s
        while True:
            self.poll()
            if done():
                return True
            if self.clock() >= t_end:
                return False
            if step is not None:
                step()
            else:
                time.sleep(0.01)

    # -- handshake -----------------------------------------------------------------------------
    def connect(self, timeout_s: float = 30.0, step=None) -> bool:
        """Wait for the autopilot's heartbeat (``step``: called while waiting, e.g. a simulator)."""
        return self._wait(lambda: self.target is not None, timeout_s, step)

    def set_guided(self, timeout_s: float = ACK_TIMEOUT_S, step=None) -> bool:
        """Switch to GUIDED; True once the ACK said ACCEPTED and a heartbeat shows GUIDED."""
        if self.target is None:
            raise RuntimeError("no autopilot yet: connect() first")
        self.acks.pop(mav.MAV_CMD_DO_SET_MODE, None)
        self.link.mav.command_long_send(*self.target, mav.MAV_CMD_DO_SET_MODE, 0,
                                        mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED, 0, 0, 0, 0, 0)
        ok = self._wait(lambda: mav.MAV_CMD_DO_SET_MODE in self.acks, timeout_s, step)
        if not ok or self.acks[mav.MAV_CMD_DO_SET_MODE] != mav.MAV_RESULT_ACCEPTED:
            return False
        return self._wait(lambda: self.mode == GUIDED, timeout_s, step)

    # -- guidance ------------------------------------------------------------------------------
    def command_turn_rate(self, u: float) -> bool:
        """Fly turn rate ``u`` (rad/s, positive left) as a heading target and acceleration limit
        (module docstring). False, and nothing sent, without a fix, a link or GUIDED."""
        if not math.isfinite(u):
            raise ValueError(f"turn rate must be finite, got {u!r}")
        if self.fix is None or self.target is None or not self.link_ok() or self.mode != GUIDED:
            return False
        speed = max(self.fix.speed, 1.0)
        if speed * abs(u) >= MIN_ACCEL_LIMIT:
            course_enu, accel = self.fix.sigma + u * LOOKAHEAD_S, speed * abs(u)
        else:
            course_enu, accel = self.fix.sigma, speed * HOLD_RATE
        heading_deg = (90.0 - math.degrees(course_enu)) % 360.0
        if heading_deg >= 360.0:  # -1e-17 % 360 is 360.0; ArduPlane refuses 360
            heading_deg = 0.0
        self.link.mav.command_int_send(*self.target, mav.MAV_FRAME_GLOBAL, mav.MAV_CMD_GUIDED_CHANGE_HEADING,
                                       0, 0, 0, heading_deg, accel, 0, 0, 0, 0.0)
        self.sent += 1
        return True

    def close(self) -> None:
        self.link.close()
