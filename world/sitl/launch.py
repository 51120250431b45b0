"""A daa-sitl aircraft that starts on the ground, as a real autopilot does: no fix at first, armed
only on request (and maybe not at the first try), launched by TAKEOFF mode (issue 29).

What a real ArduPlane SITL does (``../shared/docs/arduplane-guided.md``): about 20 s to a GPS fix
(EKF3 on GPS); the first arm right after the EKF is ready can fail ("Gyros inconsistent"), a retry
2 s later is accepted; TAKEOFF launches by itself and climbs to ``TKOFF_ALT`` (90 m in about 18 s
at about 24 m/s), then circles there. Here:

* before the fix (``gps_fix_s`` simulated seconds; ``math.inf``: never) GPS_RAW_INT reports no fix,
  EKF_STATUS_REPORT no flags, and GLOBAL_POSITION_INT a position of 0, 0 (no estimate);
* ``arm()`` is refused without a fix, and the first ``arm_refusals`` times after it;
* armed in TAKEOFF, the aircraft is launched (as from a catapult or a hand launch: our stand-in for
  the take-off roll) on its heading at its cruise airspeed, 15 m above the field, and climbs at
  the pitch limit to ``TKOFF_ALT``; there it circles (ArduPlane's TAKEOFF ends in a loiter).

Until the launch, the object answers for a stationary aircraft on the field; from it on, for the
``FixedWingSim`` that flies.
"""
from __future__ import annotations

import math

from world.sitl.vehicle import FixedWingSim

LAUNCH_HEIGHT_M = 15.0  # m above the field at which the launched aircraft is released (ours)
TKOFF_ALT_M = 100.0  # m: ArduPlane's TKOFF_ALT default is 50; the facts doc's flight set 100 (it climbed to 90)
EKF_READY = 0x1F  # EKF_STATUS_REPORT flags: attitude, horizontal and vertical velocity, relative and absolute position


class GroundStart:
    """A vehicle for ``GuidedEndpoint`` that sits on the field until launched."""

    def __init__(self, lat_deg: float, lon_deg: float, field_alt_m: float, heading_rad: float, cruise_mps: float,
                 *, gps_fix_s: float = 20.0, arm_refusals: int = 0, **vehicle):
        for name, v in (("lat", lat_deg), ("lon", lon_deg), ("field altitude", field_alt_m), ("heading", heading_rad)):
            if not math.isfinite(v):
                raise ValueError(f"{name} must be finite, got {v!r}")
        if not (math.isfinite(cruise_mps) and cruise_mps > 0):
            raise ValueError(f"cruise airspeed must be finite and > 0, got {cruise_mps!r}")
        if not (gps_fix_s >= 0):
            raise ValueError(f"time to a GPS fix must be >= 0 (inf: never), got {gps_fix_s!r}")
        self.lat0, self.lon0, self.field_alt_m, self.heading0 = lat_deg, lon_deg, field_alt_m, heading_rad
        self.cruise_mps = cruise_mps
        self.gps_fix_s, self.arm_refusals = gps_fix_s, int(arm_refusals)
        self.tkoff_alt_m = TKOFF_ALT_M
        self._vehicle_args = vehicle
        self.flying: FixedWingSim | None = None
        self.armed = False
        self.arm_attempts = 0
        self.t = 0.0
        self._in_takeoff = False

    @property
    def target_alt(self) -> float:
        return self.flying.target_alt if self.flying else self.field_alt_m

    @property
    def accel_limit(self) -> float:
        return self.flying.accel_limit if self.flying else 1.0

    @property
    def airspeed_range(self) -> tuple[float, float]:
        return self.flying.airspeed_range if self.flying else (0.8 * self.cruise_mps, 1.25 * self.cruise_mps)

    # -- what the endpoint asks -----------------------------------------------------------------
    @property
    def has_fix(self) -> bool:
        return self.t >= self.gps_fix_s

    def __getattr__(self, name):  # once flying, everything else is the flying aircraft's
        flying = self.__dict__.get("flying")
        if flying is None:
            raise AttributeError(f"{name!r}: the aircraft is on the ground")
        return getattr(flying, name)

    @property
    def lat_deg(self) -> float:
        return self.flying.lat_deg if self.flying else self.lat0

    @property
    def lon_deg(self) -> float:
        return self.flying.lon_deg if self.flying else self.lon0

    @property
    def alt_m(self) -> float:
        return self.flying.alt_m if self.flying else self.field_alt_m

    @property
    def v_ned(self):
        return self.flying.v_ned if self.flying else (0.0, 0.0, 0.0)

    @property
    def course(self) -> float:
        return self.flying.course if self.flying else self.heading0

    @property
    def groundspeed(self) -> float:
        return self.flying.groundspeed if self.flying else 0.0

    @property
    def airspeed(self) -> float:
        return self.flying.airspeed if self.flying else 0.0

    @property
    def attitude(self):
        return self.flying.attitude if self.flying else (0.0, 0.0, self.heading0)

    @property
    def rates(self):
        return self.flying.rates if self.flying else (0.0, 0.0, 0.0)

    @property
    def throttle(self) -> float:
        return self.flying.throttle if self.flying else 0.0

    def arm(self) -> str | None:
        """Arm; None if armed, else why not (the endpoint answers FAILED and says it)."""
        if not self.has_fix:
            return "PreArm: GPS: no fix"
        self.arm_attempts += 1
        if self.arm_attempts <= self.arm_refusals:
            return "PreArm: Gyros inconsistent"
        self.armed = True
        return None

    def takeoff(self) -> None:
        """TAKEOFF mode: armed, the aircraft is launched at once (and on arming while in TAKEOFF)."""
        self._in_takeoff = True
        if self.armed and self.flying is None:
            self._launch()

    def _launch(self) -> None:
        v = FixedWingSim(self.lat0, self.lon0, self.field_alt_m + LAUNCH_HEIGHT_M, self.heading0, self.cruise_mps,
                         **self._vehicle_args)
        v.t = self.t
        v.set_altitude(self.field_alt_m + self.tkoff_alt_m)
        v.enter_guided()  # the heading is held by the loiter's circle about the launch point, as TAKEOFF ends
        v.set_course(self.heading0, v.accel_limit)  # straight ahead while climbing out
        self.flying = v

    # the guidance setters act on the flying aircraft only; on the ground there is nothing to steer
    def _flying_or_none(self, name):
        return getattr(self.flying, name) if self.flying is not None else (lambda *a, **k: None)

    def set_course(self, *a, **k):
        self._flying_or_none("set_course")(*a, **k)

    def clear_heading(self):
        self._flying_or_none("clear_heading")()

    def set_guided_wp(self, *a):
        self._flying_or_none("set_guided_wp")(*a)

    def enter_guided(self):
        self._flying_or_none("enter_guided")()

    def set_airspeed(self, v):
        self._flying_or_none("set_airspeed")(v)

    def set_altitude(self, alt):
        self._flying_or_none("set_altitude")(alt)

    def step(self, duration_s: float) -> None:
        if self.flying is None:
            self.t += duration_s
            if self.armed and self._in_takeoff:
                self._launch()
            return
        self.flying.step(duration_s)
        self.t = self.flying.t
        if self._in_takeoff and self.flying.overriding and self.flying.alt_m >= self.field_alt_m + 0.95 * self.tkoff_alt_m:
            self.flying.enter_guided()  # take-off done: circle here

    def end_takeoff(self) -> None:
        """Another mode was entered: TAKEOFF's climb-out and its loiter end."""
        self._in_takeoff = False
