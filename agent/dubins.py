"""Dubins shortest paths and their time sampling, for the unicycle model of the MPC.

SI units, ENU frame (x east, y north), heading sigma counter-clockwise from +x; "L" is a
counter-clockwise (positive turn rate) arc, "R" clockwise, "S" straight.
Word solutions are the closed forms of Shkel & Lumelsky (2001), written as in the usual
normalised frame: q0 at the origin, q1 at (d, 0), radius 1, headings alpha and beta.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

WORDS = ("LSL", "LSR", "RSL", "RSR", "RLR", "LRL")
TWO_PI = 2.0 * math.pi
# Normalised (radius 1) tolerance: ~1e4 above double round-off for |d| <= ~50, yet at
# r ~ 1.8 km it is ~2e-7 m / 1e-10 rad, far below anything the MPC or the tests resolve.
_TOL = 1e-10
_CURV = {"L": 1.0, "S": 0.0, "R": -1.0}


@dataclass(frozen=True)
class DubinsPath:
    """Three segments flown in order; lengths in metres, turns at `radius` (m)."""

    word: str
    lengths: tuple[float, float, float]
    radius: float

    @property
    def length(self) -> float:
        """Total arc length (m)."""
        return float(sum(self.lengths))


def turn_radius(speed: float, max_turn_rate: float) -> float:
    """Minimum turn radius (m) of a unicycle at `speed` (m/s) and `max_turn_rate` (rad/s)."""
    if speed <= 0 or max_turn_rate <= 0:
        raise ValueError("speed and max_turn_rate must be positive")
    return speed / max_turn_rate


def mod2pi(a: float) -> float:
    """Map an angle to [0, 2pi)."""
    r = math.fmod(a, TWO_PI)
    if r < 0.0:
        r += TWO_PI
    return 0.0 if r >= TWO_PI else r  # -tiny + 2pi rounds to exactly 2pi


def _arc(a: float) -> float:
    """Outer-arc angle in [0, 2pi); a round-off 2pi - eps is really a zero-length arc."""
    a = mod2pi(a)
    return 0.0 if a > TWO_PI - _TOL else a


def _solve(word: str, d: float, a: float, b: float) -> tuple[float, float, float] | None:
    """Normalised (t, p, q) for one word, or None if the word has no solution."""
    sa, ca, sb, cb = math.sin(a), math.cos(a), math.sin(b), math.cos(b)
    cab = math.cos(a - b)
    if word in ("LSL", "RSR"):
        # Same-sense circles: p is the centre distance, so take it as a norm rather than
        # sqrt(2 + d^2 - ...), which cancels catastrophically when the circles coincide.
        sgn = 1.0 if word == "LSL" else -1.0
        x, y = d + sgn * (sa - sb), sgn * (cb - ca)
        p = math.hypot(x, y)
        if p <= _TOL:  # coincident circles: the chord direction is noise; do not turn first
            p, phi = 0.0, a
        else:
            phi = math.atan2(y, x)
        return (_arc(phi - a), p, _arc(b - phi)) if sgn > 0 else (_arc(a - phi), p, _arc(phi - b))
    if word == "LSR":
        p2 = d * d - 2.0 + 2.0 * cab + 2.0 * d * (sa + sb)
        if p2 < -_TOL:
            return None
        p = math.sqrt(max(p2, 0.0))
        phi = math.atan2(-ca - cb, d + sa + sb) - math.atan2(-2.0, p)
        return _arc(phi - a), p, _arc(phi - b)
    if word == "RSL":
        p2 = d * d - 2.0 + 2.0 * cab - 2.0 * d * (sa + sb)
        if p2 < -_TOL:
            return None
        p = math.sqrt(max(p2, 0.0))
        phi = math.atan2(ca + cb, d - sa - sb) - math.atan2(2.0, p)
        return _arc(a - phi), p, _arc(b - phi)
    # CCC: the middle arc of an optimal CCC exceeds pi, hence the 2pi - acos branch.
    sgn = 1.0 if word == "RLR" else -1.0
    c = (6.0 - d * d + 2.0 * cab + 2.0 * sgn * d * (sa - sb)) / 8.0
    if abs(c) > 1.0 + _TOL:
        return None
    p = TWO_PI - math.acos(min(1.0, max(-1.0, c)))
    phi = math.atan2(ca - cb, d - sgn * (sa - sb))
    if word == "RLR":
        t = _arc(a - phi + p / 2.0)
        return t, p, _arc(a - b - t + p)
    t = _arc(-a - phi + p / 2.0)
    return t, p, _arc(b - a - t + p)


def dubins_word(q0: Sequence[float], q1: Sequence[float], radius: float, word: str) -> DubinsPath | None:
    """Path of the given word from q0 to q1 (x, y, sigma), or None if infeasible."""
    if word not in WORDS:
        raise ValueError(f"unknown Dubins word {word!r}")
    if radius <= 0:
        raise ValueError("radius must be positive")
    dx, dy = float(q1[0]) - float(q0[0]), float(q1[1]) - float(q0[1])
    theta = math.atan2(dy, dx)
    sol = _solve(word, math.hypot(dx, dy) / radius,
                 mod2pi(float(q0[2]) - theta), mod2pi(float(q1[2]) - theta))
    if sol is None:
        return None
    # Lengths are >= 0 by construction: arcs come from mod2pi, straights from a norm or a
    # sqrt of p^2 whose round-off negatives were clipped above.
    return DubinsPath(word, tuple(v * radius for v in sol), float(radius))


def dubins_shortest(q0: Sequence[float], q1: Sequence[float], radius: float) -> DubinsPath:
    """Shortest of the six Dubins words from q0 to q1 (the first in WORDS on a tie): the words of
    ``dubins_word``, with the normalised geometry computed once for all six."""
    if radius <= 0:
        raise ValueError("radius must be positive")
    dx, dy = float(q1[0]) - float(q0[0]), float(q1[1]) - float(q0[1])
    theta = math.atan2(dy, dx)
    d, a, b = math.hypot(dx, dy) / radius, mod2pi(float(q0[2]) - theta), mod2pi(float(q1[2]) - theta)
    best, best_len = None, math.inf
    for w in WORDS:  # LSL and RSR always exist
        sol = _solve(w, d, a, b)
        if sol is not None:
            length = sum(v * radius for v in sol)
            if length < best_len:
                best, best_len = (w, sol), length
    return DubinsPath(best[0], tuple(v * radius for v in best[1]), float(radius))


def _advance(x, y, h, k, u):
    """Pose after arc length u at curvature k (1/m, 0 for straight); numpy-broadcasting.

    The chord form (length u*sinc, direction mid-heading) has no 1/k, so straights and
    arcs share one expression and no branch is needed in the vectorised sampler.
    """
    half = 0.5 * k * u
    chord = u * np.sinc(half / np.pi)
    return x + chord * np.cos(h + half), y + chord * np.sin(h + half), h + 2.0 * half


def _segment_table(q0: Sequence[float], path: DubinsPath) -> np.ndarray:
    """Rows (s_start, x, y, sigma, curvature) for the 3 segments plus the final straight."""
    x, y, h = float(q0[0]), float(q0[1]), float(q0[2])
    rows, s = [], 0.0
    for ch, ell in zip(path.word, path.lengths):
        k = _CURV[ch] / path.radius
        rows.append((s, x, y, h, k))
        # Same chord form as _advance, in scalar math: numpy on scalars would dominate the cost.
        half = 0.5 * k * ell
        chord = ell * math.sin(half) / half if half else ell
        x, y, h = x + chord * math.cos(h + half), y + chord * math.sin(h + half), h + 2.0 * half
        s += ell
    rows.append((s, x, y, h, 0.0))
    return np.array(rows)


def _poses(q0: Sequence[float], path: DubinsPath, s: np.ndarray) -> np.ndarray:
    """Poses (len(s), 3) at arc lengths s; unwrapped heading, straight past the end."""
    tab = _segment_table(q0, path)
    # Boundaries are the starts of segments 1..3; a sample on a boundary belongs to the later
    # segment with u = 0, so s = 0 and s = length reproduce the table poses exactly.
    seg = tab[np.searchsorted(tab[1:, 0], s, side="right")]
    x, y, h = _advance(seg[:, 1], seg[:, 2], seg[:, 3], seg[:, 4], s - seg[:, 0])
    return np.column_stack((x, y, h))


def dubins_pose_at(q0: Sequence[float], path: DubinsPath, s: float) -> np.ndarray:
    """Pose (3,) after arc length s (m) along `path` from q0; heading unwrapped."""
    return _poses(q0, path, np.array([float(s)]))[0]


def _sample(q0, path: DubinsPath, speed: float, n_steps: int, dt: float) -> np.ndarray:
    return _poses(q0, path, speed * dt * np.arange(n_steps + 1, dtype=float))


def sample_path(q0: Sequence[float], path: DubinsPath, speed: float, n_steps: int, dt: float = 1.0) -> np.ndarray:
    """States (n_steps+1, 3) at t = 0, dt, ... flying `path` from q0 at `speed`, then straight."""
    return _sample(q0, path, speed, n_steps, dt)


def dubins_trajectory(q0: Sequence[float], q1: Sequence[float], radius: float, speed: float,
                      n_steps: int, dt: float = 1.0) -> np.ndarray:
    """States (n_steps+1, 3) at t = 0, dt, ... flying the shortest path at `speed`, then straight."""
    return sample_path(q0, dubins_shortest(q0, q1, radius), speed, n_steps, dt)


def turn_rates_along(path: DubinsPath, speed: float, n_steps: int, dt: float = 1.0) -> np.ndarray:
    """Mean turn rate (rad/s) over each step; integrating it reproduces the sampled headings."""
    if n_steps == 1:  # a route follower's command, every tick: the same numbers in scalar arithmetic
        return np.array([_first_turn_rate(path, speed, dt)])
    # Heading changes do not depend on where the path starts, so take them from the origin; the
    # heading is the one of _poses (h + k u on each segment), without the positions.
    tab = _segment_table((0.0, 0.0, 0.0), path)
    s = speed * dt * np.arange(n_steps + 1, dtype=float)
    seg = tab[np.searchsorted(tab[1:, 0], s, side="right")]
    return np.diff(seg[:, 3] + seg[:, 4] * (s - seg[:, 0])) / dt


def _first_turn_rate(path: DubinsPath, speed: float, dt: float) -> float:
    """``turn_rates_along(path, speed, 1, dt)[0]`` without arrays: the same segment table (its
    headings and curvatures, from the origin), the same segment for each of the two samples
    (``searchsorted(..., side="right")``: the last segment starting at or before s), the same
    operations in the same order."""
    starts, heads, curvs = [], [], []
    h = s0 = 0.0
    for ch, ell in zip(path.word, path.lengths):
        k = _CURV[ch] / path.radius
        starts.append(s0)
        heads.append(h)
        curvs.append(k)
        h += 2.0 * (0.5 * k * ell)  # the table's heading update; its positions are not needed here
        s0 += ell
    starts.append(s0)
    heads.append(h)
    curvs.append(0.0)

    def heading(s: float) -> float:
        i = sum(1 for b in starts[1:] if b <= s)
        return heads[i] + curvs[i] * (s - starts[i])

    s1 = speed * dt * 1.0  # as np.arange(2, dtype=float) scaled: 0 and speed * dt * 1.0
    return (heading(s1) - heading(speed * dt * 0.0)) / dt
