"""DAIDALUS-style horizontal direction bands against the DO-365 well-clear volume, as a logic.

What NASA DAIDALUS does for horizontal directions (``DaidalusDirBands``, ``WCV_TAUMOD``; its
configuration ``DO_365B_no_SUM.conf``: ``bus_schemas.logic_settings.BandsSettings``), written again
for one aircraft of this project, once a second, on its own tracks:

1. Bands: every direction from the current one to 180 deg left and right, a ``step_hdir`` apart, is
   flown kinematically (a turn toward it at ``turn_rate``, then straight); each intruder flies
   straight with its tracked velocity (state-based, as DAIDALUS). A direction is in conflict when
   the pair violates the horizontal well-clear volume (``bus_schemas.well_clear``, DTHR/TTHR) at any
   second of the look-ahead.
2. Alert and resolution: when the route ahead (the Dubins path to the next waypoint, which the
   aircraft flies when nothing is in conflict) loses well clear within ``alerting_time``, the
   aircraft turns to the conflict-free direction nearest its current direction (DAIDALUS's
   preferred resolution: the edge of the conflict band it is in), bands over ``early_alerting_time``.
   The nearest to the course to the next waypoint was tried first: flying that band edge back
   toward the course each second, it lost well clear by up to 23 m in 13 of the 16 deterministic
   encounters (auto delay); nearest the current direction, in 2 of 16 (the head-on pairs).
3. Recovery: when no direction stays well clear, the directions that keep ``min_horizontal_recovery``
   from every intruder over the look-ahead, that distance shrunk by ``ca_factor`` a step down to the
   NMAC radius until some direction does (DAIDALUS's recovery and collision-avoidance bands); if none
   does, the direction whose closest approach is farthest.
4. Persistence and hysteresis: the side taken is kept ``persistence_time`` and then left only for a
   resolution nearer by more than ``persistence_preferred_hdir``; the route is resumed when it has
   been conflict-free for ``hysteresis_time`` (DAIDALUS: the alert is held that long), the
   resolution direction held meanwhile while it stays free.

A known weakness, kept because it is DAIDALUS's: the nearest resolution against a same-speed
intruder crossing at 45 or 90 deg is the pass in front, which the bands can only keep by turning
onto the intruder's track; the pair then flies side by side to the end of the run (15-31 km of
additional distance in those encounters).

Where it differs from DAIDALUS, and why: DAIDALUS gives bands and a preferred direction to a pilot
or an autopilot; here the logic also flies them (the turn rate toward the chosen direction, clipped
to the aircraft's limit), and the command acts after the run's response delay (policy ``common``:
DAIDALUS has no delay compensation). Horizontal only (the study is co-altitude), no sensor
uncertainty mitigation (SUM: ``DO_365B_no_SUM``); detection uses the tracks this aircraft is given.
"""
from __future__ import annotations

import math
import time

import numpy as np

from agent.logic import LogicSetup
from agent.prediction import intent_path, intent_turn_rates
from agent.route import RouteTracker
from agent.types import Decision, OwnState, Track
from bus_schemas.logic_settings import BandsSettings
from bus_schemas.well_clear import WellClearParams, horizontal_wcv

LEFT, RIGHT = 1, -1  # the side a resolution turns to (sigma counter-clockwise: left = +)


def candidate_offsets(step_deg: float) -> np.ndarray:
    """The directions of the bands relative to the current one (rad): (-180, 180] deg, ``step`` apart,
    0 included; positive = a left turn (DAIDALUS's left_hdir/right_hdir = 180 deg)."""
    n = int(math.floor(180.0 / step_deg + 1e-9))
    k = np.arange(-n, n + 1) * step_deg
    k = k[k > -180.0 + 1e-9] if n * step_deg >= 180.0 - 1e-9 else k  # -180 and +180 are one direction
    return np.radians(k)


def kinematic_paths(x: float, y: float, sigma: float, speed: float, offsets: np.ndarray, turn_rate: float,
                    times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions and velocities (C, K, 2) of a turn toward each direction ``sigma + offset`` at
    ``turn_rate``, then straight flight, at ``times`` (s from now)."""
    w = np.sign(offsets) * turn_rate  # (C,)
    t_turn = np.abs(offsets) / turn_rate
    t = times[None, :]
    tau = np.minimum(t, t_turn[:, None])  # (C, K): time spent turning so far
    heading = sigma + w[:, None] * tau
    final = sigma + offsets[:, None]
    turning = w != 0.0
    ws = np.where(turning, w, 1.0)[:, None]
    arc_x = np.where(turning[:, None], (np.sin(heading) - math.sin(sigma)) / ws, math.cos(sigma) * tau)
    arc_y = np.where(turning[:, None], (math.cos(sigma) - np.cos(heading)) / ws, math.sin(sigma) * tau)
    px = x + speed * (arc_x + np.cos(final) * (t - tau))
    py = y + speed * (arc_y + np.sin(final) * (t - tau))
    return np.stack([px, py], axis=-1), speed * np.stack([np.cos(heading), np.sin(heading)], axis=-1)


def intruder_paths(tracks: list[Track], t_now: float, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Straight-line positions and velocities (M, K, 2) of the tracked intruders at ``t_now + times``."""
    p0 = np.array([[tr.x, tr.y] for tr in tracks], float)
    v = np.array([[tr.vx, tr.vy] for tr in tracks], float)
    lead = np.array([t_now - tr.t for tr in tracks], float)
    t = lead[:, None] + times[None, :]
    return p0[:, None, :] + t[..., None] * v[:, None, :], np.broadcast_to(v[:, None, :], (len(tracks), len(times), 2))


def conflicts(own_p: np.ndarray, own_v: np.ndarray, int_p: np.ndarray, int_v: np.ndarray,
              volume: WellClearParams) -> np.ndarray:
    """(C, M) bool: candidate c loses well clear with intruder m at some sample. Own arrays (C, K, 2),
    intruder arrays (M, K, 2)."""
    s = own_p[:, None] - int_p[None]
    v = own_v[:, None] - int_v[None]
    return horizontal_wcv(s, v, volume).any(axis=-1)


def min_distances(own_p: np.ndarray, int_p: np.ndarray) -> np.ndarray:
    """(C,) the closest any intruder comes to candidate c over the samples (m)."""
    d = np.linalg.norm(own_p[:, None] - int_p[None], axis=-1)  # (C, M, K)
    return d.min(axis=(1, 2))


def nearest_on_sides(offsets: np.ndarray, ok: np.ndarray) -> dict[int, tuple[float, int]]:
    """For each side of a reference direction, the allowed candidate nearest it: side -> (angle from
    the reference (rad, >= 0), candidate index). ``offsets``: each candidate's direction minus the
    reference, wrapped to [0, 2 pi) counter-clockwise."""
    out: dict[int, tuple[float, int]] = {}
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return out
    ccw = offsets[idx]
    cw = np.mod(-ccw, 2 * math.pi)
    i = int(np.argmin(ccw))
    out[LEFT] = (float(ccw[i]), int(idx[i]))
    j = int(np.argmin(cw))
    out[RIGHT] = (float(cw[j]), int(idx[j]))
    return out


class BandsLogic:
    """One aircraft's direction bands: its route, the side it took, and when the route was free."""

    reads_intents = False  # state-based, as DAIDALUS: straight-line intruders from the tracks alone
    publishes_plan = False

    def __init__(self, setup: LogicSetup, settings: BandsSettings):
        self.s, self.speed, self.umax = settings, setup.speed, setup.max_turn_rate
        self.turn_rate = min(math.radians(settings.turn_rate_deg_s), self.umax) if settings.turn_rate_deg_s \
            else self.umax
        self.route = RouteTracker(list(setup.route))
        self.volume = WellClearParams(DMOD=settings.dthr_m, HMD_STAR=settings.dthr_m, TAUMOD=settings.tthr_s)
        self.offsets = candidate_offsets(settings.step_hdir_deg)
        self.n_look = max(1, int(math.ceil(settings.early_alerting_time_s)))
        self.times = np.arange(self.n_look + 1, dtype=float)  # 1 s samples, as the world's (paper §II-A)
        self.n_alert = max(1, int(math.ceil(settings.alerting_time_s)))  # the route is checked this far
        self.side = 0  # LEFT/RIGHT while resolving, 0 on the route
        self.side_since = -math.inf
        self.route_free_since: float | None = None
        self.target: float | None = None  # the direction resolved to (rad), held through the hysteresis

    def _route_path(self, own: OwnState, waypoint) -> tuple[np.ndarray, np.ndarray, float]:
        states, u = intent_path(own.pose, waypoint, self.speed, self.umax, self.n_look)
        vel = self.speed * np.stack([np.cos(states[:, 2]), np.sin(states[:, 2])], axis=-1)
        return states[:, :2], vel, float(u[0])

    def _choose_side(self, t: float, sides: dict[int, tuple[float, int]]) -> int:
        if self.side in sides:
            other = sides.get(-self.side)
            held = t - self.side_since < self.s.persistence_time_s
            better = other is not None and \
                other[0] < sides[self.side][0] - math.radians(self.s.persistence_preferred_hdir_deg)
            if held or not better:
                return self.side
        side = min(sides, key=lambda k: (round(sides[k][0], 9), -k))  # the nearer; a tie (to 1e-9 rad) goes left
        self.side_since = t
        return side

    def decide(self, own: OwnState, tracks: list[Track]) -> Decision:
        t0 = time.perf_counter()
        d = self._decide(own, tracks)
        d.info["solve_time_s"] = time.perf_counter() - t0  # the decision's time, recorded with the command
        return d

    def _decide(self, own: OwnState, tracks: list[Track]) -> Decision:
        s = self.s
        waypoint = self.route.update(own)
        if not tracks:  # nothing to check the route against: only its first turn rate is needed
            return self._fly_route(float(intent_turn_rates(own.pose, waypoint, self.speed, self.umax, 1)[0]), [])
        route_p, route_v, u_route = self._route_path(own, waypoint)
        int_p, int_v = intruder_paths(tracks, own.t, self.times)
        k = self.n_alert + 1
        on_route = conflicts(route_p[None, :k], route_v[None, :k], int_p[:, :k], int_v[:, :k], self.volume)[0]
        threats = [tr.ac_id for tr, c in zip(tracks, on_route) if c]
        if not threats:
            if self.route_free_since is None:
                self.route_free_since = own.t
            if self.side == 0 or own.t - self.route_free_since >= s.hysteresis_time_s:
                return self._fly_route(u_route, threats)
        else:
            self.route_free_since = None
        own_p, own_v = kinematic_paths(own.x, own.y, own.sigma, self.speed, self.offsets, self.turn_rate, self.times)
        free = ~conflicts(own_p, own_v, int_p, int_v, self.volume).any(axis=1)
        if not threats and self.target is not None:  # hysteresis: hold the resolution while it stays free
            held = int(np.argmin(np.abs(np.remainder(own.sigma + self.offsets - self.target + math.pi,
                                                     2 * math.pi) - math.pi)))
            if free[held]:
                return self._turn_to(own, held, "bands:hysteresis", threats, free)
        from_current = np.mod(self.offsets, 2 * math.pi)  # DAIDALUS resolves from the current direction
        sides = nearest_on_sides(from_current, free)
        status = "bands:resolve"
        if not sides:  # no direction stays well clear: recovery bands, shrinking to the NMAC radius
            status = "bands:recovery"
            dmin = min_distances(own_p, int_p)
            radius = s.min_horizontal_recovery_m
            while not sides and radius >= s.horizontal_nmac_m:
                sides = nearest_on_sides(from_current, dmin >= radius)
                radius *= 1.0 - s.ca_factor
            if not sides:
                best = int(np.argmax(dmin))
                self.side = LEFT if self.offsets[best] >= 0 else RIGHT
                return self._turn_to(own, best, status, threats, free)
        self.side = self._choose_side(own.t, sides)
        return self._turn_to(own, sides[self.side][1], status, threats, free)

    def _fly_route(self, u_route: float, threats: list[int]) -> Decision:
        self.side, self.target, self.side_since = 0, None, -math.inf
        return Decision(turn_rate=float(min(max(u_route, -self.umax), self.umax)),
                        info={"status": "bands:route", "threats": threats})

    def _turn_to(self, own: OwnState, c: int, status: str, threats: list[int], free: np.ndarray) -> Decision:
        offset = float(self.offsets[c])
        self.target = own.sigma + offset
        u = math.copysign(min(abs(offset), self.turn_rate), offset) if offset else 0.0  # within one 1 s step
        return Decision(turn_rate=float(u), info={"status": status, "threats": threats,
                                                  "heading_offset_deg": round(math.degrees(offset), 3),
                                                  "free_directions": int(free.sum())})


def build(setup: LogicSetup, settings: BandsSettings) -> BandsLogic:
    """The factory of the logic ``bands`` (bus_schemas.logics)."""
    return BandsLogic(setup, settings)
