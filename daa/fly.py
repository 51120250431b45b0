"""`daa fly`: a paper encounter flown around a real MAVLink autopilot, which is the truth of AC2.

Composition (like ``daa.runner``, it imports both sides). The autopilot answers at a MAVLink
address: ArduPlane or PX4 SITL on the user's machine, a real aircraft's link, or ``daa-sitl
--on-ground``. It starts on the ground and cannot be placed, so:

1. ``agent.takeoff.get_airborne`` gets it airborne and into GUIDED (fix, TAKEOFF, arm with retry,
   climb), unless it is already flying;
2. the encounter is built around where it is when ready (``encounter_around``): the run's ENU
   origin is its position there, AC2 starts at (0, 0) on its course at its ground speed, and AC1,
   the unicycle intruder, is placed so that both reach AC2's planned position ``t_cpa`` s later
   (the paper's planned HMD 0), crossing at the relative track asked for;
3. the world steps on the autopilot's clock: each step sends the turn rate the delay line releases
   (``AutopilotLink.command_turn_rate``), waits until the autopilot's ``time_boot_ms`` has advanced
   a step, and takes AC2's truth from its telemetry (``ExternalAutopilot``). The run goes at the
   autopilot's speed-up (real time for a real aircraft); the result records the clock and the
   speed-up measured.

An autopilot that gets no fix, refuses to arm, does not climb or goes silent fails the run: exit 1,
and the result file, if asked for, says ``status: failed``, why, and the steps flown.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

from agent.autopilot import AutopilotLink, Origin
from agent.takeoff import TakeoffFailed, TakeoffPlan, get_airborne  # TakeoffFailed, TakeoffPlan: daa.cli's too
from bus_schemas.units import FT, KT
from bus_schemas.vocabulary import SITL
from daa.errors import RunFailed
from world.scenario import Scenario, scenario_from_dict

SILENCE_S = 3.0  # wall s without the autopilot's clock advancing: it is gone (agent.autopilot.LINK_TIMEOUT_S)
CONNECT_S = 30.0  # wall s to the first heartbeat


__all__ = ["AutopilotGone", "ExternalAutopilot", "Ready", "TakeoffFailed", "TakeoffPlan", "connect_and_get_airborne",
           "encounter_around", "ready_here", "warm_up"]


class AutopilotGone(RunFailed):
    """The external autopilot stopped answering, or refused guidance, during the run."""


@dataclass(frozen=True)
class Ready:
    """Where the autopilot is when it is ready: geodetic point, ENU course and ground speed."""

    lat_deg: float
    lon_deg: float
    alt_m: float
    sigma: float
    speed: float


class ExternalAutopilot:
    """AC2's truth from an autopilot's telemetry (``world.engine.ExternalDynamics``)."""

    def __init__(self, link: AutopilotLink, origin_alt_m: float):
        self.link, self.origin_alt_m = link, origin_alt_m
        self.t0_boot: float | None = None  # the autopilot's clock at the run's t = 0 (its first step)
        self.t0_wall = time.monotonic()
        self.start_offset_m: float | None = None  # how far it had flown from the frame's origin by then
        self.steps = 0

    def advance(self, turn_rate: float, dt: float) -> tuple[float, float, float, float, float]:
        ap = self.link
        ap.poll()
        if self.t0_boot is None:  # t = 0: it has flown on (held its course) while the run was built
            self.t0_boot, self.t0_wall = ap.boot_s, time.monotonic()
            self.start_offset_m = math.hypot(ap.fix.x, ap.fix.y)
            lat, lon, alt = ap.geo  # the frame moves with it, so that the truth starts where the scenario does
            ap.origin = Origin(lat, lon, self.origin_alt_m)
            self.frame_origin = (lat, lon, self.origin_alt_m)
        if not ap.command_turn_rate(turn_rate):
            raise AutopilotGone(f"aircraft 2: the autopilot took no guidance at step {self.steps} "
                                f"(link {'up' if ap.link_ok() else 'lost'}, mode {ap.mode})")
        goal = self.t0_boot + (self.steps + 1) * dt - 1e-3
        last, last_wall = ap.boot_s, time.monotonic()
        while ap.boot_s < goal:
            time.sleep(0.002)
            ap.poll()
            if ap.boot_s != last:
                last, last_wall = ap.boot_s, time.monotonic()
            elif time.monotonic() - last_wall > SILENCE_S:
                raise AutopilotGone(f"aircraft 2: the autopilot went silent at t={self.steps * dt:.0f} s "
                                    f"(no telemetry for {SILENCE_S:g} s)")
        self.steps += 1
        f = ap.fix
        return f.x, f.y, self.origin_alt_m + f.z, f.sigma, f.speed

    def report(self) -> dict:
        wall = time.monotonic() - self.t0_wall
        flown = (self.link.boot_s or 0.0) - (self.t0_boot or 0.0)
        return {"clock": "autopilot", "autopilot_s": round(flown, 3), "wall_s": round(wall, 3),
                "speed_up": round(flown / wall, 3) if wall > 0 else None, "guidance_sent": self.link.sent,
                "turn_gain_k": round(self.link.k, 3),
                "start_offset_m": None if self.start_offset_m is None else round(self.start_offset_m, 1),
                "frame_origin": getattr(self, "frame_origin", None)}

    def close(self) -> None:
        self.link.close()


def encounter_around(ready: Ready, rel_track_deg: float, *, equipage: str = "partial", intruder_speed: float | None = None,
                     t_cpa: float = 300.0, duration: float = 600.0, logic: str = "mpc", policy: str | None = None,
                     logic_settings: dict | None = None, seed: int = 0) -> Scenario:
    """The paper's encounter geometry around the autopilot's ready pose (module docstring)."""
    for what, v in (("track", rel_track_deg), ("t_cpa", t_cpa), ("duration", duration)):
        if not math.isfinite(v):
            raise ValueError(f"{what} must be finite, got {v!r}")
    if not 0.0 < t_cpa < duration:
        raise ValueError(f"t_cpa must be within the run (0, {duration:g}) s, got {t_cpa:g}")
    v2 = ready.speed
    v1 = v2 if intruder_speed is None else intruder_speed
    if not (v1 > 0 and v2 > 0):
        raise ValueError(f"speeds must be > 0 (autopilot {v2:.1f} m/s, intruder {v1!r})")
    s2 = ready.sigma
    track2 = (90.0 - math.degrees(s2)) % 360.0
    track1 = (track2 - rel_track_deg) % 360.0  # AC2 flies rel_track clockwise of AC1 (paper §IV)
    s1 = math.radians(90.0 - track1)
    cx, cy = v2 * t_cpa * math.cos(s2), v2 * t_cpa * math.sin(s2)
    x1, y1 = cx - v1 * t_cpa * math.cos(s1), cy - v1 * t_cpa * math.sin(s1)
    rest = duration - t_cpa
    alt_ft = ready.alt_m / FT
    data = {
        "name": f"fly-{rel_track_deg:g}deg-{equipage}", "duration_s": duration, "seed": seed, "delay": "auto",
        "logic": logic, "logic_settings": dict(logic_settings or {}),
        "origin": {"lat_deg": ready.lat_deg, "lon_deg": ready.lon_deg, "alt_m": ready.alt_m},
        "aircraft": [
            {"id": 1, "x_m": x1, "y_m": y1, "alt_ft": alt_ft, "track_deg": track1, "speed_kt": v1 / KT,
             "equipped": equipage == "all",
             "route": [{"x_m": cx + v1 * rest * math.cos(s1), "y_m": cy + v1 * rest * math.sin(s1), "track_deg": track1}]},
            {"id": 2, "x_m": 0.0, "y_m": 0.0, "alt_ft": alt_ft, "track_deg": track2, "speed_kt": v2 / KT,
             "equipped": True, "dynamics": SITL,
             "route": [{"x_m": v2 * duration * math.cos(s2), "y_m": v2 * duration * math.sin(s2), "track_deg": track2}]},
        ],
    }
    if policy is not None:
        data["policy"] = policy
    return scenario_from_dict(data, data["name"])


def connect_and_get_airborne(url: str, plan: TakeoffPlan, signing_key: bytes | None = None) -> tuple[AutopilotLink, Ready]:
    """An AutopilotLink to ``url``, the autopilot airborne in GUIDED, and where it then is."""
    link = AutopilotLink(url, Origin(0.0, 0.0, 0.0), signing_key=signing_key)
    try:
        if not link.connect(CONNECT_S):
            raise TakeoffFailed(f"no heartbeat from the autopilot at {url} within {CONNECT_S:g} s")
        get_airborne(link, plan)
        return link, ready_here(link, plan.ack_timeout_s)
    except BaseException:
        link.close()
        raise


def ready_here(link: AutopilotLink, timeout_s: float = 5.0) -> Ready:
    """Where the autopilot is now; the link's frame becomes ENU at that point."""
    link.poll()
    lat, lon, alt = link.geo
    link.origin = Origin(lat, lon, alt)
    link.fix = None
    if not link.wait_fix(timeout_s):
        raise TakeoffFailed("no position from the autopilot once airborne")
    return Ready(lat, lon, alt, link.fix.sigma, link.fix.speed)


def warm_up(logic: str) -> None:
    """Import and compile what the first step would (the MPC's kernels), so that the run starts
    where the autopilot was found ready, not seconds of flight later."""
    import importlib

    importlib.import_module("daa.runner")  # agents, world, codec

    if logic == "mpc":
        from agent.sqp import warm_up_kernels

        warm_up_kernels()
