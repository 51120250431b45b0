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
  the present course is held with a = V ``HOLD_RATE``.
* Closed loop on the course rate (``turn_loop="adaptive"``, the default). A real ArduPlane flies
  72-77 % of the rate that heading target and limit ask for (``../shared/docs/arduplane-guided.md``:
  its airframe turns below the coordinated rate of its bank); another autopilot's gains do other
  things. So each command compares the course rate of the last ``RATE_WINDOW_S`` of telemetry with
  the command, once the command has been steady that long plus ``SETTLE_S``, and an adaptive factor
  k (``K_LIMITS``) scales both the heading lead and the acceleration limit: k u ``LOOKAHEAD_S`` and
  k V |u|. k is the autopilot's identified turn-rate gain; it is kept across commands. ``"open"``:
  k = 1 always (the adapter before issue 29).
* Link supervision: no heartbeat for ``LINK_TIMEOUT_S`` -> ``link_ok`` is False and guidance is
  withheld (``command_turn_rate`` returns False), until heartbeats come back; the caller records
  ``autopilot_lost`` / ``autopilot_back``.
"""
from __future__ import annotations

import math
import os
import time
from collections import deque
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
TURN_LOOPS = ("adaptive", "open")
RATE_WINDOW_S = 2.0  # s of telemetry the course rate is measured over (as on the real ArduPlane, the facts doc)
SETTLE_S = 5.0  # s a command must have been steady before the window: the roll-in and its overshoot (about 5 s) are not learnt as a gain
K_LIMITS = (0.5, 3.0)  # the adaptive factor's range (the facts doc; the real ArduPlane settled at 1.36)
K_GAIN = 0.2  # exponent of the measured ratio applied per update: a fifth of the log-error each second, slow against the 2-3 s the rate takes to show a new k (ours: 0.5 oscillated on daa-sitl)
MIN_ADAPT_RATE = math.radians(0.25)  # rad/s: below this the measured rate is too noisy to learn from (ours)
STEADY_SHARE = 0.1  # commands within 10 % of each other count as one steady command (ours)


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
                 signing_key: bytes | None = None, turn_loop: str = "adaptive"):
        """``signing_key``: MAVLink 2 signing (32 bytes, shared with the autopilot): everything sent is
        signed, and anything received unsigned or signed with another key is dropped (counted in
        ``rejected``), so a third party on the link can neither steer nor spoof the aircraft."""
        if turn_loop not in TURN_LOOPS:
            raise ValueError(f"turn loop must be one of {TURN_LOOPS}, got {turn_loop!r}")
        self.origin, self.clock, self.turn_loop = origin, clock, turn_loop
        self.k = 1.0  # the autopilot's identified turn-rate gain (adaptive loop)
        self._courses: deque = deque()  # (t, course ENU) of recent fixes
        self._commands: deque = deque()  # (t, u) of recent commands
        self.link = mavutil.mavlink_connection(url, source_system=source_system, source_component=190,
                                               dialect="ardupilotmega")
        if signing_key is not None:
            self.link.setup_signing(signing_key, sign_outgoing=True)
        self.target: tuple[int, int] | None = None
        self.mode: int | None = None
        self.last_heartbeat: float | None = None
        self.fix: OwnFix | None = None
        self.acks: dict[int, int] = {}  # last result per command
        self.mission_ack: int | None = None  # the last MISSION_ACK's result
        self.armed = False  # the heartbeat's MAV_MODE_FLAG_SAFETY_ARMED
        self.gps_fix_type = 0  # GPS_RAW_INT.fix_type
        self.ekf_flags = 0  # EKF_STATUS_REPORT.flags
        self.relative_alt_m: float | None = None  # GLOBAL_POSITION_INT.relative_alt: above home
        self.boot_s: float | None = None  # the autopilot's own clock (GLOBAL_POSITION_INT.time_boot_ms)
        self.last_text = ""  # the last STATUSTEXT (why an arm was refused)
        self.geo: tuple[float, float, float] | None = None  # the last position: lat, lon (deg), alt (m, MSL)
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
            self.armed = bool(m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
            self.last_heartbeat = self.clock()
        elif kind == "GLOBAL_POSITION_INT":
            self.boot_s, self.relative_alt_m = m.time_boot_ms * 1e-3, m.relative_alt * 1e-3
            if self.gps_fix_type < 3 and m.lat == 0 and m.lon == 0:
                return  # no position estimate yet (before the first fix)
            lat, lon = m.lat * 1e-7, m.lon * 1e-7
            self.geo = (lat, lon, m.alt * 1e-3)
            o = self.origin
            e, n, u = pymap3d.geodetic2enu(lat, lon, m.alt * 1e-3, o.lat_deg, o.lon_deg, o.alt_m)
            # the velocity is north/east at the aircraft; the run's frame is north/east at the origin
            # (they differ by the meridians' convergence, 0.17 deg at 18 km east of 47 deg N)
            ve, vn, _ = pymap3d.uvw2enu(*pymap3d.enu2uvw(m.vy * 0.01, m.vx * 0.01, 0.0, lat, lon),
                                        o.lat_deg, o.lon_deg)
            self.fix = OwnFix(self.clock(), float(e), float(n), float(u), math.atan2(vn, ve), math.hypot(vn, ve))
            self._courses.append((self.fix.t, self.fix.sigma))
            while self._courses and self._courses[0][0] < self.fix.t - 2.0 * RATE_WINDOW_S:
                self._courses.popleft()
        elif kind == "COMMAND_ACK":
            self.acks[int(m.command)] = int(m.result)
        elif kind == "MISSION_ACK":
            self.mission_ack = int(m.type)
        elif kind == "GPS_RAW_INT":
            self.gps_fix_type = int(m.fix_type)
        elif kind == "EKF_STATUS_REPORT":
            self.ekf_flags = int(m.flags)
        elif kind == "STATUSTEXT":
            self.last_text = str(m.text)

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

    def wait_fix(self, timeout_s: float = 30.0, step=None) -> bool:
        """Wait for the first GLOBAL_POSITION_INT (so that GUIDED can hold the course at once)."""
        return self._wait(lambda: self.fix is not None, timeout_s, step)

    def set_guided(self, timeout_s: float = ACK_TIMEOUT_S, step=None, hold: bool = False) -> bool:
        """Switch to GUIDED; True once the ACK said ACCEPTED and a heartbeat shows GUIDED. ``hold``:
        hold the present course as soon as the switch is accepted (entering GUIDED starts a loiter;
        an in-process run's clock runs through the handshake, a lock-step world's does not)."""
        if self.target is None:
            raise RuntimeError("no autopilot yet: connect() first")
        self.acks.pop(mav.MAV_CMD_DO_SET_MODE, None)
        self.link.mav.command_long_send(*self.target, mav.MAV_CMD_DO_SET_MODE, 0,
                                        mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED, 0, 0, 0, 0, 0)
        ok = self._wait(lambda: mav.MAV_CMD_DO_SET_MODE in self.acks, timeout_s, step)
        if not ok or self.acks[mav.MAV_CMD_DO_SET_MODE] != mav.MAV_RESULT_ACCEPTED:
            return False
        if hold and self.fix is not None:
            self._send_heading(self.fix.sigma, max(self.fix.speed, 1.0) * HOLD_RATE)
        return self._wait(lambda: self.mode == GUIDED, timeout_s, step)

    # -- guidance ------------------------------------------------------------------------------
    def command_turn_rate(self, u: float) -> bool:
        """Fly turn rate ``u`` (rad/s, positive left) as a heading target and acceleration limit
        (module docstring). False, and nothing sent, without a fix, a link or GUIDED."""
        if not math.isfinite(u):
            raise ValueError(f"turn rate must be finite, got {u!r}")
        if self.fix is None or self.target is None or not self.link_ok() or self.mode != GUIDED:
            return False
        now = self.clock()
        self._commands.append((now, u))
        while self._commands and self._commands[0][0] < now - RATE_WINDOW_S - SETTLE_S - 1.0:
            self._commands.popleft()
        if self.turn_loop == "adaptive":
            self._adapt(u, now)
        speed = max(self.fix.speed, 1.0)
        if speed * abs(u) >= MIN_ACCEL_LIMIT:
            course_enu, accel = self.fix.sigma + self.k * u * LOOKAHEAD_S, self.k * speed * abs(u)
        else:
            course_enu, accel = self.fix.sigma, speed * HOLD_RATE
        self._send_heading(course_enu, accel)
        return True

    def measured_turn_rate(self) -> float | None:
        """Course rate (rad/s, positive left) over the last ``RATE_WINDOW_S`` of telemetry."""
        if len(self._courses) < 2:
            return None
        t1, c1 = self._courses[-1]
        old = [(t, c) for t, c in self._courses if t <= t1 - RATE_WINDOW_S + 1e-6]
        if not old:
            return None
        t0, c0 = old[-1]
        return math.remainder(c1 - c0, 2.0 * math.pi) / (t1 - t0) if t1 > t0 else None

    def _adapt(self, u: float, now: float) -> None:
        """One update of k from the last window, if the command was steady over it and before it."""
        if abs(u) < MIN_ADAPT_RATE:
            return
        since = now - RATE_WINDOW_S - SETTLE_S
        window = [c for t, c in self._commands if t >= since - 1e-6]
        if self._commands[0][0] > since + 1e-6 or any(abs(c - u) > STEADY_SHARE * abs(u) for c in window):
            return
        r = self.measured_turn_rate()
        if r is None or r * u <= 0.0:
            return  # turning the other way (a reversal still rolling through): nothing to learn
        ratio = abs(u) / abs(r)
        self.k = min(K_LIMITS[1], max(K_LIMITS[0], self.k * ratio ** K_GAIN))

    def _send_heading(self, course_enu: float, accel: float) -> None:
        heading_deg = (90.0 - math.degrees(course_enu)) % 360.0
        if heading_deg >= 360.0:  # -1e-17 % 360 is 360.0; ArduPlane refuses 360
            heading_deg = 0.0
        self.link.mav.command_int_send(*self.target, mav.MAV_FRAME_GLOBAL, mav.MAV_CMD_GUIDED_CHANGE_HEADING,
                                       0, 0, 0, heading_deg, accel, 0, 0, 0, 0.0)
        self.sent += 1

    def close(self) -> None:
        self.link.close()
