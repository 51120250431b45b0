"""Random traffic in a circular airspace at a given density: the scenarios of a density experiment.

The standard evaluation of conflict resolution (BlueSky's density experiments, after Hoekstra and
Ellerbroek) flies random traffic through an airspace at increasing densities. A flight here
enters on the airspace's edge at a uniform bearing, heads for an exit point on the edge across
it (its bearing the opposite one, give or take ``EXIT_SPREAD_DEG``), at a speed uniform in a
range, and leaves the run when it leaves the airspace (``world.scenario.AirspaceSpec``). The run
starts in steady state: the mean number of aircraft in the airspace is the density times its area
from t = 0 (the first ones placed along their tracks), and flights keep entering as a Poisson
process whose rate keeps that mean (Little's law: rate = mean count / mean flight time).

No flight enters, and none starts, closer than ``SPAWN_SEPARATION_M`` to another within
``SPAWN_CLEAR_S`` of straight flight (a flight that cannot be placed so in ``SPAWN_TRIES`` draws is
left out, and counted): a conflict that starts at a spawn is a property of the generator, not of
the logic. Everything drawn comes from one stream of the seed (``world.streams``), so the same
seed gives the same traffic, whatever logic flies it (common random numbers across logics).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bus_schemas.units import KT, NM
from world import streams
from world.scenario import Scenario, scenario_from_dict

DENSITY_AREA_NM2 = 10_000.0  # the unit of density: aircraft per 10,000 NM^2 (BlueSky's experiments)
EXIT_SPREAD_DEG = 90.0  # the exit's bearing: the entry's opposite +- this (ours: a chord >= 1.41 R)
SPAWN_SEPARATION_M = 3.0 * NM  # ours: beyond the MPC's rho (1.8 NM, paper §IV) and DMOD (0.66 NM)
SPAWN_CLEAR_S = 60.0  # s of straight flight a new flight must stay SPAWN_SEPARATION_M from the others
SPAWN_TRIES = 200  # draws of a flight's geometry before it is left out
TRAFFIC = 0x7AF  # the stream purpose of the traffic's draws (world.streams)


@dataclass(frozen=True)
class TrafficSpec:
    """What a traffic scenario is drawn from. Units at the user's edge: NM, knots, seconds."""

    density: float  # aircraft per 10,000 NM^2, the mean number in the airspace
    seed: int = 0
    radius_nm: float = 12.0
    duration_s: float = 900.0
    speed_kt: tuple[float, float] = (100.0, 140.0)
    equipped_share: float = 1.0  # the share of flights with the logic (the others fly their route blind)
    logic: str = "mpc"
    logic_settings: dict | None = None
    policy: str = "predict"  # the delay policy (paper §III-B; bus_schemas.vocabulary.Policy)
    delay: float | str = "auto"
    sensor_errors: bool = False
    surveillance_range_nm: float | None = None
    alt_ft: float = 8000.0

    def __post_init__(self):
        for name in ("density", "radius_nm", "duration_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"traffic {name} must be a positive number, got {v!r}")
        lo, hi = self.speed_kt
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
            raise ValueError(f"traffic speed_kt must be (low, high) with 0 < low <= high, got {self.speed_kt!r}")
        if not 0.0 <= self.equipped_share <= 1.0:
            raise ValueError(f"traffic equipped_share must be in [0, 1], got {self.equipped_share!r}")
        if not (isinstance(self.seed, int) and self.seed >= 0):
            raise ValueError(f"traffic seed must be an integer >= 0, got {self.seed!r}")

    @property
    def name(self) -> str:
        return f"traffic-r{self.radius_nm:g}-d{self.density:g}-s{self.seed}"

    @property
    def mean_count(self) -> float:
        """The mean number of aircraft in the airspace."""
        return self.density * math.pi * self.radius_nm ** 2 / DENSITY_AREA_NM2


def mean_chord_m(radius_m: float, spread_deg: float = EXIT_SPREAD_DEG) -> float:
    """The mean length of a flight's track, 2 R sin(delta / 2), the bearings' difference delta
    uniform in 180 +- spread deg: delta / 2 is uniform in 90 +- h deg (h = spread / 2), and the mean
    of sin over it is sin(h) / h (h in rad)."""
    h = math.radians(spread_deg) / 2.0
    return 2.0 * radius_m * (math.sin(h) / h if h > 0 else 1.0)


def mean_flight_s(radius_m: float, v_lo: float, v_hi: float) -> float:
    """The mean time a flight spends in the airspace: mean chord x mean of 1 / speed (uniform speed)."""
    inv = math.log(v_hi / v_lo) / (v_hi - v_lo) if v_hi > v_lo else 1.0 / v_lo
    return mean_chord_m(radius_m) * inv


@dataclass(frozen=True)
class Flight:
    enter_s: float
    x0: float  # m, where it enters (on the edge) or starts (inside, at t = 0)
    y0: float
    course: float  # rad, ENU (counter-clockwise from east)
    speed: float  # m/s
    exit_x: float  # m, where its track leaves the airspace
    exit_y: float
    equipped: bool

    def position(self, t: float) -> tuple[float, float]:
        d = (t - self.enter_s) * self.speed
        return self.x0 + d * math.cos(self.course), self.y0 + d * math.sin(self.course)

    @property
    def exit_s(self) -> float:
        return self.enter_s + math.hypot(self.exit_x - self.x0, self.exit_y - self.y0) / self.speed


def _clear(f: Flight, others: list[Flight]) -> bool:
    """``f`` keeps SPAWN_SEPARATION_M from every other flight over its first SPAWN_CLEAR_S s, both
    straight, while the other is in the airspace."""
    ts = f.enter_s + np.linspace(0.0, SPAWN_CLEAR_S, 13)
    fx, fy = f.x0, f.y0
    c, s = math.cos(f.course), math.sin(f.course)
    for g in others:
        if g.exit_s < f.enter_s or g.enter_s > ts[-1]:
            continue
        live = (ts >= g.enter_s) & (ts <= g.exit_s)
        dt_f, dt_g = ts - f.enter_s, ts - g.enter_s
        dx = (fx + dt_f * f.speed * c) - (g.x0 + dt_g * g.speed * math.cos(g.course))
        dy = (fy + dt_f * f.speed * s) - (g.y0 + dt_g * g.speed * math.sin(g.course))
        if np.any(live & (np.hypot(dx, dy) < SPAWN_SEPARATION_M)):
            return False
    return True


def draw_flights(spec: TrafficSpec) -> tuple[list[Flight], int]:
    """The flights of ``spec`` in order of entry, and how many could not be placed clear."""
    rng = streams.stream(spec.seed, streams.encounter_key(spec.name), TRAFFIC)
    R = spec.radius_nm * NM
    v_lo, v_hi = spec.speed_kt[0] * KT, spec.speed_kt[1] * KT
    n0 = int(rng.poisson(spec.mean_count))
    rate = spec.mean_count / mean_flight_s(R, v_lo, v_hi)
    arrivals, t = [], 0.0
    while True:
        t += float(rng.exponential(1.0 / rate))
        if t >= spec.duration_s:
            break
        arrivals.append(t)
    flights: list[Flight] = []
    skipped = 0
    for k, t_enter in enumerate([0.0] * n0 + arrivals):
        for _ in range(SPAWN_TRIES):
            a_in = float(rng.uniform(0.0, 2.0 * math.pi))
            a_out = a_in + math.pi + math.radians(float(rng.uniform(-EXIT_SPREAD_DEG, EXIT_SPREAD_DEG)))
            speed = float(rng.uniform(v_lo, v_hi))
            equipped = bool(rng.random() < spec.equipped_share)
            xi, yi = R * math.cos(a_in), R * math.sin(a_in)
            xo, yo = R * math.cos(a_out), R * math.sin(a_out)
            course = math.atan2(yo - yi, xo - xi)
            if k < n0:  # in flight at t = 0: somewhere along its track
                f_along = float(rng.uniform(0.0, 1.0))
                xi, yi = xi + f_along * (xo - xi), yi + f_along * (yo - yi)
            f = Flight(t_enter, xi, yi, course, speed, xo, yo, equipped)
            if _clear(f, flights):
                flights.append(f)
                break
        else:
            skipped += 1
    return flights, skipped


def traffic_scenario(spec: TrafficSpec) -> tuple[Scenario, dict]:
    """The scenario of ``spec`` and what was drawn (counts, the spawn rule), for the results."""
    flights, skipped = draw_flights(spec)
    R = spec.radius_nm * NM
    aircraft = []
    for i, f in enumerate(flights, start=1):
        track_deg = (90.0 - math.degrees(f.course)) % 360.0  # aviation: clockwise from north
        aircraft.append({
            "id": i, "x_m": f.x0, "y_m": f.y0, "alt_ft": spec.alt_ft, "track_deg": track_deg,
            "speed_kt": f.speed / KT, "equipped": f.equipped, "enter_s": round(f.enter_s, 6),
            "route": [{"x_m": f.exit_x, "y_m": f.exit_y, "track_deg": track_deg}],
        })
    if not aircraft:
        raise ValueError(f"{spec.name}: no flight was drawn (density {spec.density:g} over "
                         f"{spec.duration_s:g} s): raise the density or the duration")
    data = {"name": spec.name, "duration_s": spec.duration_s, "seed": spec.seed, "delay": spec.delay,
            "sensor_errors": spec.sensor_errors, "logic": spec.logic, "policy": spec.policy, "aircraft": aircraft,
            "airspace": {"radius_m": R}}
    if spec.logic_settings:
        data["logic_settings"] = dict(spec.logic_settings)
    if spec.surveillance_range_nm is not None:
        data["surveillance_range_m"] = spec.surveillance_range_nm * NM
    sc = scenario_from_dict(data, spec.name)
    info = {"flights": len(flights), "left_out": skipped, "mean_count": spec.mean_count,
            "entered_at_start": sum(1 for f in flights if f.enter_s == 0.0),
            "spawn_separation_m": SPAWN_SEPARATION_M, "spawn_clear_s": SPAWN_CLEAR_S,
            "exit_spread_deg": EXIT_SPREAD_DEG, "stream": {"seed": spec.seed, "purpose": TRAFFIC,
                                                           "encounter": spec.name}}
    return sc, info
