"""A fixed-wing aircraft for SITL runs: JSBSim flight dynamics under an autopilot inner loop.

Flight dynamics: JSBSim (the ``jsbsim`` package, with its bundled aircraft). The default model is
``DHC6`` (de Havilland Canada DHC-6 Twin Otter): at 8000 ft it trims from 120 to 150 kt
(throttle 0.75 at 120 kt, 0.86 at 140 kt); JSBSim's Cessna 310 and PC-7 do not trim there, and
its C182 not above 120 kt (measured with ``FGFDMExec.do_trim(1)``).

Two lateral loops fly a heading target and its centripetal acceleration limit a
(``MAV_CMD_GUIDED_CHANGE_HEADING``):

* ``loop="arduplane"`` (the default): ArduPlane's GUIDED loop (``world.sitl.arduplane``: the
  ``guidedHeading`` PID on the heading error, a bank demand within atan(a / g) and
  ``ROLL_LIMIT_DEG``, the roll controller's ``RLL2SRV_TCONST``), with its latching: the override is
  flown until cleared, then the guided waypoint is circled. Below the roll-rate demand: a rate loop on
  the aileron (ours, per airframe, ``ROLL_RATE_GAINS``), as ArduPlane's tuned ``RLL_RATE_*`` would be.
* ``loop="rate"``: the project's earlier loop, kinder than ArduPlane: course -> turn rate
  (proportional, clipped to a / V); turn rate -> bank: phi = atan(V w / g) plus a PI correction on
  the turn-rate error, never beyond the bank of a / V, within ``roll_limit_deg``, slewed at
  ``roll_slew_deg_s``; bank -> aileron: PID on the roll angle and rate. It flies a commanded turn
  rate within 2-6 % in a steady turn (tests/test_sitl.py). Kept because it is what an autopilot
  tuned to hold a turn rate does: the adapter must track on both (issue 29).

Both: rudder centred (the DHC6 turns with under 0.1 deg of side slip; a yaw damper we tried excited
its Dutch roll); altitude -> pitch: PD on the altitude error and climb rate, within
``pitch_limit_deg``; pitch -> elevator: PID on the pitch angle and rate (positive elevator is nose
down in JSBSim); airspeed -> throttle: PI about the trim throttle (ours; ArduPlane's TECS does both).

Airframes: ``DHC6`` at 120-150 kt, and ``J3Cub`` (Piper J-3 Cub), which trims at 22-28 m/s, for
the about 25 m/s of ArduPilot's own SITL ``plane`` model (``../shared/docs/arduplane-guided.md``).

Units: SI at the interface (m, m/s, rad, s); JSBSim's feet and knots are converted here only.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import jsbsim
import pymap3d

from bus_schemas.units import FT, KT
from world.sitl.arduplane import GuidedHeading, GuidedParams, loiter_bank, roll_rate_demand

G = 9.80665  # m/s^2
DEFAULT_MODEL = "DHC6"
# Integrators run only near the set point (ours): integrating the lag of a roll-in overshoots the turn rate
INTEGRATE_BELOW_RATE = math.radians(0.2)  # rad/s of turn-rate error
INTEGRATE_BELOW_ROLL = math.radians(3.0)  # rad of roll error
RESET_CHANGE = 0.1  # share of the acceleration limit: a larger change is a new turn rate (integrators reset)
FDM_RATE_HZ = 100.0  # JSBSim steps per second (ours: the roll loop needs well above its 2 Hz bandwidth)
LOOPS = ("arduplane", "rate")


@dataclass(frozen=True)
class RollRateGains:
    """Roll-rate demand -> aileron (normalised), per airframe: ours, tuned on each JSBSim model as
    ArduPlane's AUTOTUNE tunes ``RLL_RATE_FF/P/I`` on a real airframe."""

    ff: float  # aileron per rad/s of demanded roll rate
    kp: float  # aileron per rad/s of roll-rate error
    ki: float  # aileron per rad of roll-rate error (integral): holds the bank against the airframe


ROLL_RATE_GAINS = {"DHC6": RollRateGains(ff=0.5, kp=0.8, ki=1.0),
                   "J3Cub": RollRateGains(ff=0.5, kp=0.8, ki=1.0)}
DEFAULT_ROLL_RATE_GAINS = RollRateGains(ff=0.5, kp=0.8, ki=1.0)


@dataclass(frozen=True)
class AutopilotGains:
    """Inner-loop gains and limits (ours, tuned on the DHC6; see the module docstring)."""

    course_gain: float = 0.5  # 1/s: turn rate per rad of course error
    roll_limit_deg: float = 30.0  # bank limit whatever the acceleration limit (ArduPlane ROLL_LIMIT_DEG is 45)
    roll_kp: float = 2.5  # aileron per rad of roll error
    roll_ki: float = 0.6  # aileron per rad s of roll error (holds the bank in a turn)
    roll_kd: float = 0.6  # aileron per rad/s of roll rate
    rate_kp: float = 2.0  # rad of bank per rad/s of turn-rate error
    rate_ki: float = 1.0  # rad of bank per rad of turn-rate error (integral): the turn rate, not the bank, is held
    roll_slew_deg_s: float = 5.0  # bank command rate limit: no overshoot of the turn rate on roll-in
    alt_kp: float = 0.004  # rad of pitch per m of altitude error
    alt_kd: float = 0.02  # rad of pitch per m/s of climb rate
    pitch_limit_deg: float = 10.0
    pitch_kp: float = 3.0  # elevator per rad of pitch error
    pitch_ki: float = 0.5  # elevator per rad s
    pitch_kd: float = 1.5  # elevator per rad/s of pitch rate
    speed_kp: float = 0.05  # throttle per m/s of airspeed error
    speed_ki: float = 0.01  # throttle per m


def wrap_pi(a: float) -> float:
    return math.remainder(a, 2.0 * math.pi)


class FixedWingSim:
    """One aircraft: ``step(dt)`` advances the truth; targets are set as the autopilot's are."""

    def __init__(self, lat_deg: float, lon_deg: float, alt_m: float, course_rad: float, airspeed_mps: float,
                 *, model: str = DEFAULT_MODEL, gains: AutopilotGains = AutopilotGains(),
                 loop: str = "arduplane", guided: GuidedParams = GuidedParams(),
                 roll_rate_gains: RollRateGains | None = None, airspeed_range: tuple[float, float] | None = None,
                 fdm_rate_hz: float = FDM_RATE_HZ):
        """``airspeed_range``: what CHANGE_SPEED may ask (ArduPlane's ARSPD_FBW_MIN/MAX belong to the
        airframe); by default 0.8-1.25 x the initial airspeed (ours)."""
        if loop not in LOOPS:
            raise ValueError(f"loop must be one of {LOOPS}, got {loop!r}")
        for name, v in (("lat", lat_deg), ("lon", lon_deg), ("alt", alt_m), ("course", course_rad),
                        ("airspeed", airspeed_mps)):
            if not math.isfinite(v):
                raise ValueError(f"{name} must be finite, got {v!r}")
        if airspeed_mps <= 0:
            raise ValueError(f"airspeed must be > 0, got {airspeed_mps!r}")
        self.g, self.dt = gains, 1.0 / fdm_rate_hz
        self.loop, self.guided = loop, guided
        self.model = model
        self.rr = roll_rate_gains or ROLL_RATE_GAINS.get(model, DEFAULT_ROLL_RATE_GAINS)
        self.airspeed_range = airspeed_range or (0.8 * airspeed_mps, 1.25 * airspeed_mps)
        jsbsim.FGJSBBase().debug_lvl = 0  # no start-up banner on stdout
        fdm = jsbsim.FGFDMExec(None)
        fdm.set_debug_level(0)
        if not fdm.load_model(model):
            raise ValueError(f"JSBSim cannot load aircraft model {model!r}")
        fdm.set_dt(self.dt)
        fdm["ic/h-sl-ft"] = alt_m / FT
        fdm["ic/vt-kts"] = airspeed_mps / KT
        fdm["ic/psi-true-deg"] = math.degrees(course_rad) % 360.0
        fdm["ic/lat-geod-deg"] = lat_deg
        fdm["ic/long-gc-deg"] = lon_deg
        fdm["ic/gamma-deg"] = 0.0
        if not fdm.run_ic():
            raise RuntimeError("JSBSim rejected the initial conditions")
        fdm["propulsion/set-running"] = -1
        self.n_engines = fdm.get_propulsion().get_num_engines()
        for e in range(self.n_engines):
            fdm[f"fcs/mixture-cmd-norm[{e}]"] = 0.87
            fdm[f"fcs/throttle-cmd-norm[{e}]"] = 0.8
        try:
            fdm.do_trim(1)  # full trim: straight and level at the initial speed
        except Exception as err:  # JSBSim raises a bare "Trim Failed"
            raise RuntimeError(f"{model} does not trim at {airspeed_mps / KT:.0f} kt, {alt_m / FT:.0f} ft: {err}") from None
        self.fdm = fdm
        self.trim_throttle = float(fdm["fcs/throttle-cmd-norm[0]"])
        self.trim_pitch = math.radians(float(fdm["attitude/theta-deg"]))
        self.t = 0.0
        # autopilot targets: hold what the aircraft does at the start (an override on its course)
        self.target_course = course_rad
        self.heading_type = "cog"  # "cog" (course over ground) or "heading" (yaw)
        self.overriding = True  # a heading target is flown; False: the guided waypoint is circled
        self.guided_wp: tuple[float, float] = (lat_deg, lon_deg)
        self.accel_limit = G * math.tan(math.radians(self.roll_limit_deg))
        self._heading = GuidedHeading(guided)
        self._rate_cmd_i = 0.0
        self.target_airspeed = airspeed_mps
        self.target_alt = alt_m
        self._roll_i = 0.0
        self._phi_cmd = 0.0
        self._rate_i = 0.0
        self._pitch_i = 0.0
        self._speed_i = 0.0
        self.bank_cmd = 0.0  # the bank the lateral loop asks for (rad), for logs and tests

    # -- truth ---------------------------------------------------------------------------------
    @property
    def lat_deg(self) -> float:
        return float(self.fdm["position/lat-geod-deg"])

    @property
    def lon_deg(self) -> float:
        return float(self.fdm["position/long-gc-deg"])

    @property
    def alt_m(self) -> float:
        return float(self.fdm["position/h-sl-ft"]) * FT

    @property
    def v_ned(self) -> tuple[float, float, float]:
        f = self.fdm
        return (float(f["velocities/v-north-fps"]) * FT, float(f["velocities/v-east-fps"]) * FT,
                float(f["velocities/v-down-fps"]) * FT)

    @property
    def course(self) -> float:
        """Course over ground, rad clockwise from true north."""
        vn, ve, _ = self.v_ned
        return math.atan2(ve, vn)

    @property
    def groundspeed(self) -> float:
        vn, ve, _ = self.v_ned
        return math.hypot(vn, ve)

    @property
    def airspeed(self) -> float:
        return float(self.fdm["velocities/vt-fps"]) * FT

    @property
    def throttle(self) -> float:
        return float(self.fdm["fcs/throttle-cmd-norm[0]"])

    @property
    def attitude(self) -> tuple[float, float, float]:
        """Roll, pitch, yaw (rad; yaw clockwise from true north)."""
        f = self.fdm
        return float(f["attitude/phi-rad"]), float(f["attitude/theta-rad"]), float(f["attitude/psi-rad"])

    @property
    def rates(self) -> tuple[float, float, float]:
        f = self.fdm
        return float(f["velocities/p-rad_sec"]), float(f["velocities/q-rad_sec"]), float(f["velocities/r-rad_sec"])

    # -- autopilot targets ------------------------------------------------------------------------
    @property
    def roll_limit_deg(self) -> float:
        return self.guided.ROLL_LIMIT_DEG if self.loop == "arduplane" else self.g.roll_limit_deg

    def set_course(self, course_rad: float, accel_limit: float, heading_type: str = "cog") -> None:
        """A heading override (CHANGE_HEADING): latched until ``clear_heading`` or ``enter_guided``."""
        if not (math.isfinite(course_rad) and math.isfinite(accel_limit) and accel_limit > 0):
            raise ValueError("course and acceleration limit must be finite, the limit > 0")
        if heading_type not in ("cog", "heading"):
            raise ValueError(f"heading type must be 'cog' or 'heading', got {heading_type!r}")
        if abs(accel_limit - self.accel_limit) > RESET_CHANGE * self.accel_limit:
            self._rate_i = self._roll_i = 0.0  # a new turn rate: what was learnt for the old one does not apply
        self.target_course, self.accel_limit, self.heading_type = course_rad, accel_limit, heading_type
        self.overriding = True
        self._heading.new_target()

    def clear_heading(self) -> None:
        """HEADING_TYPE_DEFAULT or DO_REPOSITION: the override ends; the guided waypoint is flown."""
        self.overriding = False

    def set_guided_wp(self, lat_deg: float, lon_deg: float) -> None:
        """A guided waypoint (circled once no heading override is active)."""
        if not (math.isfinite(lat_deg) and math.isfinite(lon_deg) and abs(lat_deg) <= 90.0):
            raise ValueError(f"waypoint must be a finite latitude/longitude, got {lat_deg!r}, {lon_deg!r}")
        self.guided_wp = (lat_deg, lon_deg)

    def enter_guided(self) -> None:
        """ModeGuided::_enter: the guided waypoint is where the aircraft is; no override."""
        self.guided_wp = (self.lat_deg, self.lon_deg)
        self.overriding = False

    def set_airspeed(self, airspeed_mps: float) -> None:
        if not (math.isfinite(airspeed_mps) and airspeed_mps > 0):
            raise ValueError("airspeed must be finite and > 0")
        self.target_airspeed = airspeed_mps

    def set_altitude(self, alt_m: float) -> None:
        if not math.isfinite(alt_m):
            raise ValueError("altitude must be finite")
        self.target_alt = alt_m

    # -- stepping --------------------------------------------------------------------------------
    def step(self, duration_s: float) -> None:
        """Advance the truth by ``duration_s`` (a multiple of the FDM step), flying the targets."""
        n = max(1, round(duration_s / self.dt))
        for _ in range(n):
            self._control()
            if not self.fdm.run():
                raise RuntimeError("JSBSim stopped")
            self.t += self.dt

    def max_turn_rate(self) -> float:
        """The turn rate (rad/s) the current acceleration limit allows at the current speed."""
        return min(self.accel_limit, G * math.tan(math.radians(self.roll_limit_deg))) / max(self.groundspeed, 1.0)

    def _loiter(self) -> float:
        """Bank (rad) that circles the guided waypoint."""
        az, _, dist = pymap3d.geodetic2aer(self.lat_deg, self.lon_deg, self.alt_m, *self.guided_wp, self.alt_m)
        return loiter_bank(float(dist), math.radians(float(az)), self.course, self.groundspeed, self.guided)

    def _control(self) -> None:
        f = self.fdm
        phi, _, _ = self.attitude
        p, _, _ = self.rates
        v = max(self.airspeed, 1.0)
        if self.loop == "arduplane":
            self._lateral_arduplane(phi, p, v)
        else:
            w = None if self.overriding else G * math.tan(self._loiter()) / v
            self._lateral_rate(phi, p, v, w)
        f["fcs/rudder-cmd-norm"] = 0.0
        self._longitudinal()

    def _lateral_arduplane(self, phi: float, p: float, v: float) -> None:
        """ModeGuided::update's roll branch, then the roll controller, then the airframe's rate loop."""
        if self.overriding:
            now = self.course if self.heading_type == "cog" else self.attitude[2]
            bank_cmd = self._heading.bank(wrap_pi(self.target_course - now), self.accel_limit, self.dt)
        else:
            bank_cmd = self._loiter()
        rate_cmd = roll_rate_demand(bank_cmd, phi, self.guided)
        e = rate_cmd - p
        self._rate_cmd_i = max(-0.3, min(0.3, self._rate_cmd_i + e * self.dt))
        self.bank_cmd = bank_cmd
        self.fdm["fcs/aileron-cmd-norm"] = _clip(self.rr.ff * rate_cmd + self.rr.kp * e + self.rr.ki * self._rate_cmd_i)

    def _lateral_rate(self, phi: float, p: float, v: float, w_loiter: float | None) -> None:
        """The earlier loop: course -> turn rate (<= a / V) -> bank (<= roll limit) -> aileron."""
        g, f, dt = self.g, self.fdm, self.dt
        w_max = self.max_turn_rate()
        if w_loiter is None:
            w = max(-w_max, min(w_max, g.course_gain * wrap_pi(self.target_course - self.course)))
        else:
            w_max = G * math.tan(math.radians(g.roll_limit_deg)) / v
            w = max(-w_max, min(w_max, w_loiter))
        # feed-forward bank of a coordinated turn, corrected by the integral of the turn-rate error
        psidot = float(f["velocities/psidot-rad_sec"])
        if abs(w - psidot) < INTEGRATE_BELOW_RATE and abs(self._phi_cmd - phi) < INTEGRATE_BELOW_ROLL:
            self._rate_i = max(-0.2, min(0.2, self._rate_i + (w - psidot) * dt))  # no wind-up while rolling in
        phi_cmd = math.atan(v * w / G) + g.rate_kp * (w - psidot) + g.rate_ki * self._rate_i
        phi_max = math.atan(v * w_max / G)  # the correction may trim the bank, never exceed the limit's
        phi_cmd = max(-phi_max, min(phi_max, phi_cmd))
        lim = math.radians(g.roll_limit_deg)
        phi_cmd = max(-lim, min(lim, phi_cmd))
        slew = math.radians(g.roll_slew_deg_s) * dt
        phi_cmd = self._phi_cmd = max(self._phi_cmd - slew, min(self._phi_cmd + slew, phi_cmd))
        e_phi = phi_cmd - phi
        if abs(e_phi) < INTEGRATE_BELOW_ROLL:
            self._roll_i = max(-0.5, min(0.5, self._roll_i + e_phi * dt))
        self.bank_cmd = phi_cmd
        f["fcs/aileron-cmd-norm"] = _clip(g.roll_kp * e_phi + g.roll_ki * self._roll_i - g.roll_kd * p)

    def _longitudinal(self) -> None:
        g, f, dt = self.g, self.fdm, self.dt
        _, theta, _ = self.attitude
        _, q, _ = self.rates
        v = max(self.airspeed, 1.0)
        # altitude -> pitch -> elevator (positive = nose down)
        _, _, vd = self.v_ned
        plim = math.radians(g.pitch_limit_deg)
        theta_cmd = self.trim_pitch + g.alt_kp * (self.target_alt - self.alt_m) + g.alt_kd * vd
        theta_cmd = max(self.trim_pitch - plim, min(self.trim_pitch + plim, theta_cmd))
        e_th = theta_cmd - theta
        self._pitch_i = max(-0.5, min(0.5, self._pitch_i + e_th * dt))
        f["fcs/elevator-cmd-norm"] = _clip(-(g.pitch_kp * e_th + g.pitch_ki * self._pitch_i - g.pitch_kd * q))
        # speed -> throttle
        e_v = self.target_airspeed - v
        self._speed_i = max(-20.0, min(20.0, self._speed_i + e_v * dt))
        thr = min(1.0, max(0.0, self.trim_throttle + g.speed_kp * e_v + g.speed_ki * self._speed_i))
        for e in range(self.n_engines):
            f[f"fcs/throttle-cmd-norm[{e}]"] = thr


def _clip(x: float, lim: float = 1.0) -> float:
    return max(-lim, min(lim, x))

