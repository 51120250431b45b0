"""Which neighbours can matter within a look-ahead: a range that grows with the speeds.

Whatever two aircraft do, the distance between them shrinks at most at the sum of their speeds. So
a neighbour now farther than ``radius + (v_own + v_other) * T`` cannot come within ``radius`` in the
next T seconds however either turns, and one nearer may: the filter keeps every neighbour that any
prediction flown at those speeds could bring into conflict, a far one turning in included, and its
cost grows with the neighbours within that range, not with the aircraft in the airspace.

The neighbour's speed is the faster of what is sensed and what its published plan flies (its
fastest step): its prediction may follow either (agent.prediction). A track observed before now
(``Track.t`` < now) has moved since, at most that speed times the age, which widens the range by as
much. The own aircraft's speed is its own (constant in the paper's model, §II-A).
"""
from __future__ import annotations

import math

import numpy as np

from agent.types import OwnState, Track


def plan_speed(track: Track) -> float:
    """The fastest step of the neighbour's published plan (m/s); 0 without one."""
    plan = track.plan
    if plan is None or len(plan.xy) < 2:
        return 0.0
    step = np.diff(np.asarray(plan.xy, dtype=float), axis=0)
    return float(np.hypot(step[:, 0], step[:, 1]).max() / plan.dt)


def reach_m(own_speed: float, other_speed: float, look_ahead_s: float, radius_m: float, age_s: float = 0.0) -> float:
    """The farthest a neighbour can be now and still come within ``radius_m`` of the own aircraft
    within ``look_ahead_s``, when it was sensed ``age_s`` ago."""
    return radius_m + own_speed * look_ahead_s + other_speed * (look_ahead_s + max(0.0, age_s))


def may_conflict(own: OwnState, track: Track, look_ahead_s: float, radius_m: float) -> bool:
    """True unless ``track`` is too far to come within ``radius_m`` of ``own`` within the look-ahead."""
    v = max(track.speed, plan_speed(track))
    d = math.hypot(track.x - own.x, track.y - own.y)
    return d <= reach_m(own.speed, v, look_ahead_s, radius_m, own.t - track.t)
