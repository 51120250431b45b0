"""Which neighbours can matter within a look-ahead: a range that grows with the speeds.

Whatever two aircraft do, the distance between them shrinks at most at the sum of their speeds. So
a neighbour now farther than ``radius + (v_own + v_other) * T`` cannot come within ``radius`` in the
next T seconds however either turns, and one nearer may: the filter keeps every neighbour that any
prediction flown at those speeds could bring into conflict, a far one turning in included, and its
cost grows with the neighbours within that range, not with the aircraft in the airspace.

The neighbour's speed is the faster of what is sensed and what its published plan flies (its
fastest step, or a bound on it): its prediction may follow either (agent.prediction). A track
observed before now (``Track.t`` < now) has moved since, at most that speed times the age, which
widens the range by as much. The own aircraft's speed is its own (constant in the paper's model, §II-A).

``clear_of_reference`` is the same bound sample by sample along the own reference instead of a
disk around the own aircraft: at sample k (time now + k dt) any prediction of the neighbour lies
within v (age + (k + 1) dt) of where it was sensed (the Dubins intent flies at v and its samples are
chords of it, a plan's steps are at most its fastest, the straight extensions repeat a last step),
so a neighbour whose sensed position is farther than that plus the radius from the reference at
every sample cannot be found in conflict with it, and need not be predicted at all.
"""
from __future__ import annotations

import math

import numpy as np

from agent.types import OwnState, Track
from bus_schemas.messages import MAX_SPEED


def fastest_step(xy: np.ndarray, dt: float) -> float:
    """The fastest step (m/s) of positions ``xy`` (K >= 2, 2) sampled every ``dt`` s."""
    step = np.diff(np.asarray(xy, dtype=float), axis=0)
    return float(np.hypot(step[:, 0], step[:, 1]).max() / dt)


def plan_speed(track: Track) -> float:
    """The fastest step of the neighbour's published plan (m/s), or the bound on it the plan carries
    (``speed_bound``: agent.core knows it from the plans it received, without reading a mean's
    points); 0 without a plan."""
    plan = track.plan
    if plan is None:
        return 0.0
    bound = getattr(plan, "speed_bound", None)
    if bound is not None:
        return bound
    if len(plan.xy) < 2:
        return 0.0
    return fastest_step(plan.xy, plan.dt)


def reach_m(own_speed: float, other_speed: float, look_ahead_s: float, radius_m: float, age_s: float = 0.0) -> float:
    """The farthest a neighbour can be now and still come within ``radius_m`` of the own aircraft
    within ``look_ahead_s``, when it was sensed ``age_s`` ago."""
    return radius_m + own_speed * look_ahead_s + other_speed * (look_ahead_s + max(0.0, age_s))


def may_conflict(own: OwnState, track: Track, look_ahead_s: float, radius_m: float) -> bool:
    """True unless ``track`` is too far to come within ``radius_m`` of ``own`` within the look-ahead."""
    v = max(track.speed, plan_speed(track))
    d = math.hypot(track.x - own.x, track.y - own.y)
    return d <= reach_m(own.speed, v, look_ahead_s, radius_m, own.t - track.t)


def near_neighbours(own: OwnState, tracks: list[Track], look_ahead_s: float, radius_m: float,
                    keep=frozenset()) -> list[Track]:
    """The tracks ``may_conflict`` keeps, and those whose id is in ``keep``, in their order: the same
    test on arrays. A plan's fastest step is only computed for a track beyond the reach of its sensed
    speed and within that of the wire's speed limit (bus_schemas.messages.MAX_SPEED): in a wide
    airspace most tracks are decided by their sensed speed alone."""
    if not tracks:
        return []
    x = np.array([tr.x for tr in tracks]) - own.x
    y = np.array([tr.y for tr in tracks]) - own.y
    vx, vy = np.array([tr.vx for tr in tracks]), np.array([tr.vy for tr in tracks])
    age = np.maximum(own.t - np.array([tr.t for tr in tracks]), 0.0)
    d = np.hypot(x, y)
    base = radius_m + own.speed * look_ahead_s
    ok = d <= base + np.hypot(vx, vy) * (look_ahead_s + age)
    maybe = ~ok & (d <= base + MAX_SPEED * (look_ahead_s + age))
    for i in np.flatnonzero(maybe):
        if tracks[i].plan is not None:
            ok[i] = d[i] <= base + plan_speed(tracks[i]) * (look_ahead_s + age[i])
    return [tr for tr, k in zip(tracks, ok) if k or tr.ac_id in keep]


# m added to the reach of clear_of_reference: rounding in the predictions' sums (ours; they are
# sums of some hundred steps of ~100 m, exact to far below a millimetre)
REFERENCE_BOUND_SLACK_M = 1.0


def clear_of_reference(ref_xy: np.ndarray, t: float, dt: float, tracks: list[Track], radius_m: float) -> list[bool]:
    """For each track, True when no prediction of it (agent.prediction, extended straight to the
    length of ``ref_xy``) can come within ``radius_m`` of the own reference ``ref_xy`` ((K, 2+), its
    sample k at time t + k dt) at the same sample: module docstring. A plan's fastest step is only
    computed for a track the sensed speed alone would clear."""
    if not tracks:
        return []
    ref = np.asarray(ref_xy, dtype=float)[:, :2]
    p0 = np.array([(tr.x, tr.y) for tr in tracks])
    d = np.hypot(ref[None, :, 0] - p0[:, None, 0], ref[None, :, 1] - p0[:, None, 1])  # (n, K)
    steps = (np.arange(len(ref)) + 1.0) * dt  # one step more: a track's lead is rounded to whole steps
    age = np.maximum(t - np.array([tr.t for tr in tracks]), 0.0)
    reach = (age[:, None] + steps[None, :])  # s, times the speed below
    v = np.maximum(np.array([tr.speed for tr in tracks]), 1e-3)  # prediction.predict_track's floor
    margin = np.min(d - v[:, None] * reach, axis=1) - REFERENCE_BOUND_SLACK_M
    out = [bool(m > radius_m) for m in margin]
    for i, tr in enumerate(tracks):
        if out[i] and tr.plan is not None:
            vp = plan_speed(tr)
            if vp > v[i]:
                out[i] = bool(np.min(d[i] - vp * reach[i]) - REFERENCE_BOUND_SLACK_M > radius_m)
    return out
