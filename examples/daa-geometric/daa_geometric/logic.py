"""The resolver itself: straight-line closest approach, turn away at the full rate, else go home."""
from __future__ import annotations

import math

from agent.logic import LogicSetup
from agent.route import RouteTracker
from agent.types import Decision, OwnState, Track

from daa_geometric import GeometricSettings


def closest_approach(own: OwnState, tr: Track) -> tuple[float, float, float]:
    """(time to CPA >= 0 s, miss distance m, cross product of the relative position and velocity at
    CPA: positive when the intruder passes on the own aircraft's left)."""
    px, py = tr.x - own.x, tr.y - own.y
    vx, vy = tr.vx - own.speed * math.cos(own.sigma), tr.vy - own.speed * math.sin(own.sigma)
    vv = vx * vx + vy * vy
    t = max(0.0, -(px * vx + py * vy) / vv) if vv > 1e-9 else 0.0
    cx, cy = px + vx * t, py + vy * t
    return t, math.hypot(cx, cy), math.cos(own.sigma) * cy - math.sin(own.sigma) * cx


class GeometricLogic:
    """Turns away from the most urgent predicted intrusion; back on its route when there is none."""

    reads_intents = False  # it needs only the tracks (agent.logic.Logic)
    publishes_plan = False

    def __init__(self, setup: LogicSetup, settings: GeometricSettings):
        self.s, self.umax, self.route = settings, setup.max_turn_rate, RouteTracker(list(setup.route))

    def decide(self, own: OwnState, tracks: list[Track]) -> Decision:
        wp = self.route.update(own)
        threats = [(t, side) for t, miss, side in (closest_approach(own, tr) for tr in tracks)
                   if t <= self.s.lookahead_s and miss < self.s.protected_radius_m]
        if threats:
            _, side = min(threats)  # the soonest: turn so that it passes further on the side it passes
            return Decision(turn_rate=-self.umax if side > 0 else self.umax, info={"status": "geometric:avoid"})
        if wp is None:
            return Decision(turn_rate=0.0, info={"status": "geometric:route"})
        bearing = math.atan2(wp.y - own.y, wp.x - own.x)
        err = math.remainder(bearing - own.sigma, 2 * math.pi)
        u = max(-self.umax, min(self.umax, self.s.heading_gain * err))
        return Decision(turn_rate=u, info={"status": "geometric:route"})


def build(setup: LogicSetup, settings: GeometricSettings) -> GeometricLogic:
    return GeometricLogic(setup, settings)
