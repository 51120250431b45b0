"""The paper's encounter grid (paper §IV): 4 relative tracks x 2 speeds, planned HMD 0.

Our choices, where the paper is silent:
- The planned tracks cross at the origin at T_CPA_S = 300 s, the middle of the 600 s run, so each
  aircraft has 300 s to see the conflict and 300 s to get back to its route.
- Each aircraft's route is one waypoint: its planned position at the end of the run, with its
  planned track. AC1 flies track 000 (north); AC2's track is the relative track, clockwise.
- Positions are ENU metres with the conflict point at the origin, co-altitude at 8000 ft.
"""
from __future__ import annotations

import math

from bus_schemas.units import KT
from bus_schemas.vocabulary import EQUIPAGES, SITL
from world.scenario import Scenario, scenario_from_dict

RELATIVE_TRACKS_DEG = (45.0, 90.0, 135.0, 180.0)  # AC2 track relative to AC1 (paper §IV)
AC2_SPEEDS_KT = (120.0, 140.0)  # AC1 flies 120 kt (paper §IV)
AC1_SPEED_KT = 120.0
ALTITUDE_FT = 8000.0  # co-altitude (paper §IV)
DURATION_S = 600.0  # simulated flight per encounter (paper §IV, computation-time figure)
T_CPA_S = 300.0  # planned closest approach (ours: mid-run)
# Where the grid's conflict point is on the Earth when an aircraft flies daa-sitl (ours: any open
# point works; the paper places its encounters nowhere in particular)
SITL_ORIGIN = {"lat_deg": 47.0, "lon_deg": 8.0, "alt_m": 0.0}


def check_on_grid(rel_track_deg: float, ac2_speed_kt: float, any_geometry: bool = False) -> None:
    """The --track and --speed of a command line: finite, and on the paper's grid unless the user
    asked for any geometry (a slip such as 60 for 90 would otherwise fly an encounter nobody asked
    for, and it would look like a grid result)."""
    for what, v, grid in (("track", rel_track_deg, RELATIVE_TRACKS_DEG), ("speed", ac2_speed_kt, AC2_SPEEDS_KT)):
        if not math.isfinite(v):
            raise ValueError(f"--{what} must be a finite number, got {v}")
        if v not in grid and not any_geometry:
            raise ValueError(f"--{what} {v:g} is not on the paper's grid ({', '.join(f'{g:g}' for g in grid)}); "
                             "pass --any-geometry to fly it anyway")


def _aircraft(ac_id: int, track_deg: float, speed_kt: float, equipped: bool, t_cpa: float, duration: float) -> dict:
    sigma = math.radians(90.0 - track_deg)
    v = speed_kt * KT
    ux, uy = math.cos(sigma), math.sin(sigma)
    x0, y0 = -v * t_cpa * ux, -v * t_cpa * uy
    xe, ye = x0 + v * duration * ux, y0 + v * duration * uy
    return {"id": ac_id, "x_m": x0, "y_m": y0, "alt_ft": ALTITUDE_FT, "track_deg": track_deg,
            "speed_kt": speed_kt, "equipped": equipped,
            "route": [{"x_m": xe, "y_m": ye, "track_deg": track_deg}]}


def paper_encounter(rel_track_deg: float, ac2_speed_kt: float, equipage: str = "partial", *,
                    delay="auto", sensor_errors: bool = False, seed: int = 0, logic: str = "mpc",
                    policy: str = "predict", t_cpa: float = T_CPA_S, duration: float = DURATION_S,
                    logic_settings: dict | None = None, dynamics: str | None = None) -> Scenario:
    """One encounter of the grid (AC2 equipped; AC1 too with ``equipage="all"``), flying ``logic``
    with ``logic_settings`` (checked by the logic's model). ``dynamics="sitl"``: every equipped
    aircraft flies daa-sitl (JSBSim behind the MAVLink adapter) instead of the unicycle, around
    ``SITL_ORIGIN``."""
    if equipage not in EQUIPAGES:
        raise ValueError(f"equipage must be one of {EQUIPAGES}, got {equipage!r}")
    if dynamics not in (None, SITL):
        raise ValueError(f"dynamics must be None or {SITL!r}, got {dynamics!r}")
    for what, v, positive in (("track", rel_track_deg, False), ("speed", ac2_speed_kt, True),
                              ("t_cpa", t_cpa, True), ("duration", duration, True)):
        if not isinstance(v, (int, float)) or not math.isfinite(v) or (positive and v <= 0):
            raise ValueError(f"{what} must be a finite number{' > 0' if positive else ''}, got {v!r}")
    name = f"paper-{int(rel_track_deg)}deg-{int(ac2_speed_kt)}kt-{equipage}"
    data = {
        "name": name, "duration_s": duration, "seed": seed, "delay": delay,
        "sensor_errors": sensor_errors, "logic": logic, "policy": policy,
        "logic_settings": dict(logic_settings or {}),
        "aircraft": [
            _aircraft(1, 0.0, AC1_SPEED_KT, equipage == "all", t_cpa, duration),
            _aircraft(2, rel_track_deg, ac2_speed_kt, True, t_cpa, duration),
        ],
    }
    if dynamics is not None:
        data["origin"] = dict(SITL_ORIGIN)
        for ac in data["aircraft"]:
            if ac["equipped"]:
                ac["dynamics"] = dynamics
    return scenario_from_dict(data, name)


def paper_grid(equipage: str, **kw) -> list[Scenario]:
    """The 8 encounters of one table row."""
    return [paper_encounter(h, v, equipage, **kw) for h in RELATIVE_TRACKS_DEG for v in AC2_SPEEDS_KT]


def circle_encounter(n: int = 6, radius_m: float = 15_000.0, speed_kt: float = 120.0, *,
                     duration: float = DURATION_S, seed: int = 0, delay="auto", logic: str = "mpc",
                     policy: str = "predict", equipped: bool = True, name: str | None = None,
                     logic_settings: dict | None = None) -> Scenario:
    """``n`` aircraft evenly spaced on a circle, each flying through the centre toward its antipode.

    Aircraft k (id k+1) starts at bearing 360·k/n deg from the centre (the origin) with track
    bearing + 180 deg; all planned tracks meet at the centre at radius/speed seconds (planned HMD 0
    for every pair). Each route is one waypoint, the planned position at the end of the run.
    """
    if n < 2:
        raise ValueError("a circle encounter needs at least 2 aircraft")
    v = speed_kt * KT
    acs = []
    for k in range(n):
        bearing = 360.0 * k / n
        b = math.radians(bearing)
        x0, y0 = radius_m * math.sin(b), radius_m * math.cos(b)  # ENU: bearing clockwise from north
        track = (bearing + 180.0) % 360.0
        s = math.radians(90.0 - track)
        xe, ye = x0 + v * duration * math.cos(s), y0 + v * duration * math.sin(s)
        acs.append({"id": k + 1, "x_m": x0, "y_m": y0, "alt_ft": ALTITUDE_FT, "track_deg": track,
                    "speed_kt": speed_kt, "equipped": equipped,
                    "route": [{"x_m": xe, "y_m": ye, "track_deg": track}]})
    name = name or f"circle{n}-{int(radius_m / 1000)}km-{int(speed_kt)}kt"
    data = {"name": name, "duration_s": duration, "seed": seed, "delay": delay, "logic": logic,
            "policy": policy, "logic_settings": dict(logic_settings or {}), "aircraft": acs}
    return scenario_from_dict(data, name)
