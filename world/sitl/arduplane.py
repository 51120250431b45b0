"""ArduPlane's GUIDED lateral guidance, as its source does it (pure; no JSBSim, no MAVLink).

Written after ArduPlane 4.7 (``ArduPlane/mode_guided.cpp`` ``ModeGuided::update``, ``Parameters.h``
``AC_PID guidedHeading{5000, 0, 0, 0, 10, 5, 5, 5, 0}``, ``libraries/AC_PID/AC_PID.cpp``
``update_error``, ``libraries/APM_Control/AP_RollController.cpp``), our own code:

* a heading override (``MAV_CMD_GUIDED_CHANGE_HEADING``) is flown by the ``guidedHeading`` PID on
  the heading (or course) error in radians; its output is a bank angle in centidegrees, constrained
  to ``bank_limit = min(atan(a / g), ROLL_LIMIT_DEG)``, a being the command's acceleration limit.
  With the defaults the PID is proportional only: 5000 cd of bank per rad, i.e. 0.87 deg of bank
  per deg of heading error, so the bank ramps out over the last ``bank_limit / 0.87`` degrees of a
  turn, and a heading target less than that ahead is flown below the bank the limit allows;
* the integrator is reset on every accepted CHANGE_HEADING (``guidedHeading.reset_I()``) and does
  not grow while the output is saturated (``target_heading_limit``);
* the roll controller turns the bank error into a roll-rate demand with the time constant
  ``RLL2SRV_TCONST`` (0.5 s), limited to ``RLL_RATE_MAX`` (0: no limit).

What lies below the roll-rate demand (ArduPlane's rate PID and its airframe) is the airframe's
(``vehicle.FixedWingSim``); what lies above (the adapter) is the agent's.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

G = 9.80665  # m/s^2 (ArduPilot GRAVITY_MSS)


@dataclass(frozen=True)
class GuidedParams:
    """ArduPlane parameters of GUIDED lateral control, by their ArduPlane names (4.7 defaults)."""

    GUIDED_P: float = 5000.0  # cd of bank per rad of heading error (Parameters.h guidedHeading)
    GUIDED_I: float = 0.0  # cd per rad s
    GUIDED_D: float = 0.0  # cd per rad/s
    GUIDED_IMAX: float = 10.0  # cd: the integrator's bound
    GUIDED_FLTE: float = 5.0  # Hz: low-pass on the error
    GUIDED_FLTD: float = 5.0  # Hz: low-pass on the derivative
    ROLL_LIMIT_DEG: float = 45.0  # deg: ArduPlane's default bank limit
    RLL2SRV_TCONST: float = 0.5  # s: bank error -> roll-rate demand (AP_RollController)
    RLL_RATE_MAX: float = 0.0  # deg/s: roll-rate demand limit; 0 = none (ArduPlane's default)
    WP_LOITER_RAD: float = 60.0  # m: loiter radius around the guided waypoint (ArduPlane's default)

    def __post_init__(self):
        for name in ("GUIDED_P", "GUIDED_I", "GUIDED_D", "GUIDED_IMAX", "GUIDED_FLTE", "GUIDED_FLTD",
                     "ROLL_LIMIT_DEG", "RLL2SRV_TCONST", "RLL_RATE_MAX", "WP_LOITER_RAD"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
        if not 0.0 < self.ROLL_LIMIT_DEG < 90.0:
            raise ValueError(f"ROLL_LIMIT_DEG must be in (0, 90), got {self.ROLL_LIMIT_DEG!r}")
        if self.RLL2SRV_TCONST <= 0.0:
            raise ValueError("RLL2SRV_TCONST must be > 0")


def lowpass_alpha(dt: float, cutoff_hz: float) -> float:
    """AP's ``calc_lowpass_alpha_dt``: the share of a new sample in a first-order low-pass."""
    if cutoff_hz <= 0.0 or dt <= 0.0:
        return 1.0
    rc = 1.0 / (2.0 * math.pi * cutoff_hz)
    return dt / (dt + rc)


class HeadingPid:
    """The ``guidedHeading`` AC_PID as ``update_error`` runs it (cd of bank out, rad of error in)."""

    def __init__(self, p: GuidedParams):
        self.p = p
        self.reset_filter()
        self.integrator = 0.0

    def reset_filter(self) -> None:
        self._reset = True
        self.error = 0.0
        self.derivative = 0.0

    def reset_i(self) -> None:
        self.integrator = 0.0

    def update_error(self, error: float, dt: float, limit: bool) -> float:
        p = self.p
        if self._reset:
            self._reset = False
            self.error, self.derivative = error, 0.0
        else:
            last = self.error
            self.error += lowpass_alpha(dt, p.GUIDED_FLTE) * (error - self.error)
            if dt > 0.0:
                d = (self.error - last) / dt
                self.derivative += lowpass_alpha(dt, p.GUIDED_FLTD) * (d - self.derivative)
        if p.GUIDED_I > 0.0 and dt > 0.0:
            # AC_PID::update_i: no growth while the output is limited, unless it unwinds
            if not limit or self.integrator * self.error < 0.0:
                self.integrator = max(-p.GUIDED_IMAX, min(p.GUIDED_IMAX, self.integrator + self.error * p.GUIDED_I * dt))
        else:
            self.integrator = 0.0
        return self.error * p.GUIDED_P + self.integrator + self.derivative * p.GUIDED_D


def bank_limit_rad(accel_limit: float, p: GuidedParams) -> float:
    """The bank a heading override may use: atan(a / g), capped by ROLL_LIMIT_DEG (mode_guided.cpp)."""
    return min(math.atan(max(accel_limit, 0.0) / G), math.radians(p.ROLL_LIMIT_DEG))


class GuidedHeading:
    """The heading-override branch of ``ModeGuided::update``: heading error -> bank demand (rad)."""

    def __init__(self, p: GuidedParams):
        self.p = p
        self.pid = HeadingPid(p)
        self.limited = False  # guided_state.target_heading_limit

    def new_target(self) -> None:
        """An accepted CHANGE_HEADING (GCS_MAVLINK_Plane: ``guidedHeading.reset_I()``)."""
        self.pid.reset_i()

    def bank(self, error_rad: float, accel_limit: float, dt: float) -> float:
        lim_cd = math.degrees(bank_limit_rad(accel_limit, self.p)) * 100.0
        desired = self.pid.update_error(error_rad, dt, self.limited)
        self.limited = abs(desired) >= lim_cd
        return math.radians(max(-lim_cd, min(lim_cd, desired)) / 100.0)


def roll_rate_demand(bank_cmd: float, bank: float, p: GuidedParams) -> float:
    """AP_RollController: the roll rate (rad/s) that closes the bank error in RLL2SRV_TCONST."""
    rate = (bank_cmd - bank) / p.RLL2SRV_TCONST
    if p.RLL_RATE_MAX > 0.0:
        lim = math.radians(p.RLL_RATE_MAX)
        rate = max(-lim, min(lim, rate))
    return rate


def loiter_bank(dist_m: float, bearing_from_wp: float, course: float, speed: float, p: GuidedParams,
                direction: int = 1) -> float:
    """Bank (rad) to reach and circle a guided waypoint (ours, standing in for ArduPlane's L1 loiter):
    fly toward the circle of radius ``max(WP_LOITER_RAD, the tightest circle at ROLL_LIMIT_DEG)`` and
    along it clockwise (``direction`` 1, ArduPlane's default) with the centripetal feed-forward.

    Angles are clockwise from north (rad); ``bearing_from_wp`` is the aircraft's bearing seen from
    the waypoint."""
    lim = math.radians(p.ROLL_LIMIT_DEG)
    radius = max(p.WP_LOITER_RAD, 1.25 * speed * speed / (G * math.tan(lim)))
    tangent = bearing_from_wp + direction * math.pi / 2.0
    # steer onto the circle (the centre is on the turn's side): outside -> inward, inside -> outward
    correction = direction * math.atan2(dist_m - radius, radius)
    target = tangent + max(-math.pi / 3, min(math.pi / 3, correction)) if dist_m < 3.0 * radius else \
        bearing_from_wp + math.pi  # far away: straight for the waypoint
    err = math.remainder(target - course, 2.0 * math.pi)
    ff = direction * speed * speed / radius if dist_m < 3.0 * radius else 0.0
    accel = ff + speed * 0.5 * err  # 0.5 /s: course error -> turn rate (ours)
    return max(-lim, min(lim, math.atan(accel / G)))
