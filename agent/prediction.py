"""Predicted trajectories: the own reference and the neighbours' intent paths.

The paper predicts every aircraft by the Dubins path from its current state to its next waypoint,
sampled at 1 s and continued straight past the waypoint (paper §III-A). A neighbour that publishes
its planned trajectory (plan exchange) is predicted by that plan instead, extended straight.

A plan is where the neighbour intends to be in its own navigation frame; the observer knows where
the neighbour is only through surveillance. So the plan is positioned by the observation: shifted so
that at the observation's time it passes through the observed position. The sensor error of the
observation then applies to everything the observer learns of the neighbour (its shape, the turns it
will fly, is what the plan adds). Without sensor errors the shift is the plan's own prediction error
of one step, zero when the plan holds.
"""
from __future__ import annotations

import numpy as np

from agent.dubins import dubins_shortest, sample_path, turn_radius, turn_rates_along
from agent.types import Pose, Track


def straight(x: float, y: float, sigma: float, speed: float, n_steps: int, dt: float = 1.0) -> np.ndarray:
    """States (n_steps+1, 3) of straight flight."""
    k = np.arange(n_steps + 1) * dt * speed
    return np.stack([x + k * np.cos(sigma), y + k * np.sin(sigma), np.full(n_steps + 1, sigma)], axis=1)


def intent_path(pose: Pose, waypoint: Pose | None, speed: float, max_turn_rate: float, n_steps: int,
                dt: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Dubins path to the waypoint (straight without one): states (n+1, 3) and turn rates (n,)."""
    if waypoint is None:
        return straight(pose.x, pose.y, pose.sigma, speed, n_steps, dt), np.zeros(n_steps)
    q0 = (pose.x, pose.y, pose.sigma)
    path = _path_to(pose, waypoint, speed, max_turn_rate)  # once: states and turn rates of one path
    states = sample_path(q0, path, speed, n_steps, dt)
    u = turn_rates_along(path, speed, n_steps, dt)
    return states, np.minimum(np.maximum(u, -max_turn_rate), max_turn_rate)  # np.clip, cheaper


def intent_states(pose: Pose, waypoint: Pose | None, speed: float, max_turn_rate: float, n_steps: int,
                  dt: float = 1.0) -> np.ndarray:
    """The states (n+1, 3) of ``intent_path`` alone, the same numbers, without its turn rates
    (what a prediction needs)."""
    if waypoint is None:
        return straight(pose.x, pose.y, pose.sigma, speed, n_steps, dt)
    return sample_path((pose.x, pose.y, pose.sigma), _path_to(pose, waypoint, speed, max_turn_rate), speed,
                       n_steps, dt)


def intent_turn_rates(pose: Pose, waypoint: Pose | None, speed: float, max_turn_rate: float, n_steps: int,
                      dt: float = 1.0) -> np.ndarray:
    """The turn rates (n,) of ``intent_path`` alone, the same numbers, without sampling the states
    (what a route follower flies: with n = 1 about half of ``intent_path``'s cost)."""
    if waypoint is None:
        return np.zeros(n_steps)
    u = turn_rates_along(_path_to(pose, waypoint, speed, max_turn_rate), speed, n_steps, dt)
    return np.minimum(np.maximum(u, -max_turn_rate), max_turn_rate)


def _path_to(pose: Pose, waypoint: Pose, speed: float, max_turn_rate: float):
    return dubins_shortest((pose.x, pose.y, pose.sigma), (waypoint.x, waypoint.y, waypoint.sigma),
                           turn_radius(speed, max_turn_rate))


def predict_track(track: Track, t: float, max_turn_rate: float, n_steps: int, dt: float = 1.0,
                  use_plan: bool = True) -> np.ndarray:
    """Predicted positions (n_steps+1, 2) of a neighbour at times t, t+dt, ...

    With ``use_plan`` and a published plan, the plan is used (interpolated in time, extended
    straight with its last velocity, positioned by the observation: module docstring); otherwise
    the Dubins intent path from the estimated state, propagated from the estimate's time to t.
    """
    times = t + np.arange(n_steps + 1) * dt
    if use_plan and track.plan is not None and len(track.plan.xy) >= 2:
        xy = np.asarray(track.plan.xy, float)
        at_obs = plan_positions(track.plan.t0, track.plan.dt, xy, np.array([track.t]))[0]
        shift = np.array([track.x, track.y]) - at_obs
        return plan_positions(track.plan.t0, track.plan.dt, xy, times) + shift
    speed, sigma = max(track.speed, 1e-3), track.sigma
    if track.plan is not None and len(track.plan.xy) >= 2:
        # A neighbour that publishes its plan says where it is heading: its intent path starts at
        # the observed (noisy) position with the plan's velocity at the observation's time, not
        # with the observed velocity, whose error (4 m/s SD, correlated over minutes) would bend
        # the path by about 4 deg for minutes. With sensor errors and both aircraft equipped this
        # took the mean AFD of seeds 0-3 of the auto row from 1750 to 1631 m (docs/results).
        xy = np.asarray(track.plan.xy, float)
        a, b = plan_positions(track.plan.t0, track.plan.dt, xy, np.array([track.t, track.t + dt]))
        d = b - a
        if np.hypot(d[0], d[1]) > 1e-6:
            speed, sigma = float(np.hypot(d[0], d[1]) / dt), float(np.arctan2(d[1], d[0]))
    lead = max(0.0, t - track.t)
    nlead = int(round(lead / dt))
    states = intent_states(Pose(track.x, track.y, sigma), track.waypoint, speed, max_turn_rate, n_steps + nlead, dt)
    return states[nlead:, :2]


def plan_positions(t0: float, pdt: float, xy: np.ndarray, times: np.ndarray) -> np.ndarray:
    """A plan's positions (m) at ``times``: interpolated, extended straight with its last velocity."""
    s = (times - t0) / pdt
    n = len(xy)
    k = s.astype(np.intp)
    if np.array_equal(k, s):  # on the plan's own samples (times on its grid): no interpolation needed,
        out = xy[np.minimum(np.maximum(k, 0), n - 1)]  # and the general form below gives these same numbers
        beyond = k > n - 1
        if beyond.any():
            out[beyond] = xy[-1] + (s[beyond] - (n - 1))[:, None] * (xy[-1] - xy[-2])
        return out
    out = np.empty((len(times), 2))
    inside = s <= n - 1
    si = np.minimum(np.maximum(s, 0.0), n - 1)
    i0 = np.minimum(np.floor(si).astype(int), n - 2)
    f = (si - i0)[:, None]
    out[:] = xy[i0] * (1 - f) + xy[i0 + 1] * f
    vel = xy[-1] - xy[-2]
    beyond = ~inside
    out[beyond] = xy[-1] + (s[beyond] - (n - 1))[:, None] * vel
    return out
