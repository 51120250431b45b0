"""Which waypoint of its route an aircraft is flying to."""
from __future__ import annotations

import math

from agent.types import OwnState, Pose

# A waypoint counts as reached inside this many seconds of flight from it (our choice: two 1 s
# steps, so a 1 s sampled track cannot step over the capture circle).
CAPTURE_STEPS = 2.0


class RouteTracker:
    """Advances through the route: a waypoint is done when reached or when it lies behind.

    "Behind" means the aircraft has crossed the line through the waypoint perpendicular to the
    waypoint's heading, so a late aircraft never turns back for a waypoint it overflew abeam.
    """

    def __init__(self, route: list[Pose]):
        self.route = list(route)
        self.index = 0

    @property
    def waypoint(self) -> Pose | None:
        return self.route[self.index] if self.index < len(self.route) else None

    def update(self, own: OwnState) -> Pose | None:
        while self.index < len(self.route):
            wp = self.route[self.index]
            dx, dy = wp.x - own.x, wp.y - own.y
            ahead = dx * math.cos(wp.sigma) + dy * math.sin(wp.sigma)
            if math.hypot(dx, dy) <= CAPTURE_STEPS * own.speed or ahead < 0.0:
                self.index += 1
                continue
            break
        return self.waypoint
