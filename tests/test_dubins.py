"""Tests for agent.dubins: closed-form words, optimality, and time sampling."""
from __future__ import annotations

import math

import numpy as np
import pytest

from agent.dubins import (
    WORDS,
    DubinsPath,
    dubins_pose_at,
    dubins_shortest,
    dubins_trajectory,
    dubins_word,
    mod2pi,
    sample_path,
    turn_radius,
    turn_rates_along,
)

SPEED = 61.7  # m/s, the paper's cruise speed
OMEGA = math.radians(2.0)  # rad/s, max turn rate
R = turn_radius(SPEED, OMEGA)
POS_TOL, HEAD_TOL = 1e-6, 1e-9
CURV = {"L": 1.0, "S": 0.0, "R": -1.0}


def wrap(a: float) -> float:
    """Signed angle in [-pi, pi): headings are compared modulo 2pi through this."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def end_errors(q0, path: DubinsPath, q1) -> tuple[float, float]:
    """Position (m) and heading (rad, mod 2pi) error of the path's integrated end pose."""
    e = dubins_pose_at(q0, path, path.length)
    return math.hypot(e[0] - q1[0], e[1] - q1[1]), abs(wrap(e[2] - q1[2]))


def random_cases(n: int = 500, seed: int = 20240611):
    """Half far (anywhere within +-20 km), half near (within 3 r) so CCC words occur too."""
    rng = np.random.default_rng(seed)
    cases = []
    for i in range(n):
        q0 = np.array([*rng.uniform(-2e4, 2e4, 2), rng.uniform(-3 * np.pi, 3 * np.pi)])
        if i % 2:
            xy = rng.uniform(-2e4, 2e4, 2)
        else:
            xy = np.clip(q0[:2] + rng.uniform(-3 * R, 3 * R, 2), -2e4, 2e4)
        q1 = np.array([*xy, rng.uniform(-np.pi, np.pi)])
        cases.append((q0, q1, R * rng.uniform(0.8, 1.2)))
    return cases


CASES = random_cases()


def test_turn_radius():
    assert turn_radius(61.7, math.radians(2.0)) == pytest.approx(1767.57, abs=0.01)
    with pytest.raises(ValueError):
        turn_radius(61.7, 0.0)


def test_mod2pi_range():
    for a in (-1e-17, -1e-300, 0.0, 2 * math.pi, -2 * math.pi, 7.0, -7.0, 1e6):
        m = mod2pi(a)
        assert 0.0 <= m < 2 * math.pi
        assert abs(wrap(m - a)) < 1e-9


def test_shortest_reaches_goal():
    worst_pos = worst_head = 0.0
    for q0, q1, r in CASES:
        path = dubins_shortest(q0, q1, r)
        assert all(ell >= 0.0 for ell in path.lengths)
        pos, head = end_errors(q0, path, q1)
        worst_pos, worst_head = max(worst_pos, pos), max(worst_head, head)
    assert worst_pos < POS_TOL and worst_head < HEAD_TOL


def test_end_heading_is_unwrapped():
    for q0, q1, r in CASES[:100]:
        path = dubins_shortest(q0, q1, r)
        turned = sum(CURV[c] * ell for c, ell in zip(path.word, path.lengths)) / r
        assert dubins_pose_at(q0, path, path.length)[2] == pytest.approx(q0[2] + turned, abs=1e-12)


def test_shortest_is_min_over_verified_words():
    seen = set()
    for q0, q1, r in CASES:
        verified = []
        for w in WORDS:
            p = dubins_word(q0, q1, r, w)
            # Trust nothing from the solver: a candidate counts only if it really lands on q1.
            if p is None:
                continue
            pos, head = end_errors(q0, p, q1)
            if pos < POS_TOL and head < HEAD_TOL:
                verified.append(p.length)
        best = dubins_shortest(q0, q1, r)
        assert verified, "LSL/RSR should always be feasible"
        assert best.length == pytest.approx(min(verified), rel=1e-12, abs=1e-9)
        assert best.length >= math.hypot(q1[0] - q0[0], q1[1] - q0[1]) - 1e-9
        seen.add(best.word)
    assert seen == set(WORDS), f"random cases should exercise every word, got {seen}"


@pytest.mark.parametrize("word", WORDS)
def test_word_recovers_constructed_path(word):
    # Fly a known path of this word, then ask the solver for the same word: given the word,
    # CSC is unique and CCC is unique once the middle arc exceeds pi, so it must return the
    # same lengths. Most cases zero one segment: a zero outer arc is where round-off lands
    # on 2pi - eps unless snapped to 0; a zero straight is where p^2 is ~0 or just below.
    rng = np.random.default_rng(7)
    worst = 0.0
    for i in range(500):
        q0 = (*rng.uniform(-2e4, 2e4, 2), rng.uniform(-4.0, 4.0))
        ells = list(rng.uniform(0.0, 2 * math.pi - 1e-3, 3) * R)
        if word[1] == "S":
            ells[1] = rng.uniform(0.0, 2e4)
        else:
            ells[1] = rng.uniform(math.pi + 1e-3, 2 * math.pi - 1e-3) * R
        no_straight = i % 4 == 2 and word[1] == "S"
        if i % 4 < 2 or no_straight:
            ells[(0, 2, 1)[i % 4]] = 0.0  # no first arc / no last arc / no straight
        q1 = dubins_pose_at(q0, DubinsPath(word, tuple(ells), R), sum(ells))
        got = dubins_word(q0, q1, R, word)
        assert got is not None and got.word == word
        assert end_errors(q0, got, q1)[0] < POS_TOL
        if no_straight and word in ("LSL", "RSR"):
            # Coincident circles: any split of the turn works; the solver flies it all at the end.
            assert got.lengths[0] == 0.0 and got.lengths[1] == 0.0
            assert got.length <= sum(ells) + 1e-6
        elif no_straight:
            # Tangent circles: p = sqrt(p^2) turns ~1e-15 round-off in p^2 into ~3e-8 r, the
            # tangency being ill-conditioned itself; the end pose above is still exact.
            assert np.max(np.abs(np.array(got.lengths) - ells)) < 1e-3
        else:
            worst = max(worst, float(np.max(np.abs(np.array(got.lengths) - ells))))
    assert worst < 1e-6


def test_poses_on_one_turning_circle():
    # Both poses on the same turning circle: the LSL/RSR centres coincide and the chord
    # direction is pure round-off; the answer must still be the single arc between them.
    rng = np.random.default_rng(3)
    for _ in range(300):
        x0, h = rng.uniform(-2e4, 2e4, 2), rng.uniform(-4.0, 4.0)
        side, ang = rng.choice([-1.0, 1.0]), rng.uniform(1e-3, 2 * math.pi - 1e-3)
        c = x0 + side * R * np.array([-math.sin(h), math.cos(h)])
        h1 = h + side * ang
        q1 = (c[0] + side * R * math.sin(h1), c[1] - side * R * math.cos(h1), h1)
        p = dubins_shortest((*x0, h), q1, R)
        assert p.length <= ang * R + 1e-6
        assert end_errors((*x0, h), p, q1)[0] < POS_TOL


@pytest.mark.parametrize("h", [0.0, 0.3, math.pi / 2, math.pi, -2.0, 5.0])
def test_straight_ahead(h):
    q0, q1 = (100.0, -50.0, h), (100.0 + 1e4 * math.cos(h), -50.0 + 1e4 * math.sin(h), h)
    p = dubins_shortest(q0, q1, R)
    assert p.length == pytest.approx(1e4, abs=1e-6)
    assert p.word[1] == "S" and p.lengths[0] < 1e-6 and p.lengths[2] < 1e-6


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_quarter_circle(side):
    # Start and goal share the same turning circle (coincident centres: the degenerate case).
    q1 = (R, side * R, side * math.pi / 2)
    p = dubins_shortest((0.0, 0.0, 0.0), q1, R)
    assert p.length == pytest.approx(math.pi * R / 2, abs=1e-6)
    # Any word may carry it (LSL with t = 0, LSR with q = 0, ...): check the flown segments.
    flown = [(c, ell) for c, ell in zip(p.word, p.lengths) if ell > 1e-6]
    assert len(flown) == 1 and flown[0][0] == ("L" if side > 0 else "R")


def test_u_turn_in_place_needs_ccc():
    # Heading north at the origin, finish at the origin heading south. By hand: the start's
    # left circle (centre (-r,0)) and the goal's left circle (centre (r,0)) are 2r apart,
    # so the middle R circle sits at (0, +-sqrt(3) r); taking (0, sqrt(3) r) the arcs are
    # 60 deg, 300 deg, 60 deg -> 7 pi r / 3. RLR is its mirror image with the same length.
    # CSC alternatives: LSL/RSR = 270 deg + 2r + 270 deg = (3 pi + 2) r; LSR/RSL circles
    # share a centre, so they are infeasible.
    q0, q1 = (0.0, 0.0, math.pi / 2), (0.0, 0.0, -math.pi / 2)
    for w in ("LRL", "RLR"):
        p = dubins_word(q0, q1, R, w)
        assert p is not None
        assert np.allclose(p.lengths, np.array([1, 5, 1]) * math.pi * R / 3, atol=1e-6)
    for w in ("LSL", "RSR"):
        assert dubins_word(q0, q1, R, w).length == pytest.approx((3 * math.pi + 2) * R, abs=1e-6)
    for w in ("LSR", "RSL"):
        assert dubins_word(q0, q1, R, w) is None
    best = dubins_shortest(q0, q1, R)
    assert best.word in ("LRL", "RLR")
    assert best.length == pytest.approx(7 * math.pi * R / 3, abs=1e-6)


def test_coincident_poses():
    for h in (0.0, 1.0, -3.0, 10.0):
        p = dubins_shortest((5.0, 6.0, h), (5.0, 6.0, h + 2 * math.pi), R)
        assert p.length == 0.0


# --- time sampling -------------------------------------------------------------------------

N, DT = 120, 1.0
# Near cases so the path ends inside the 120 s horizon and the post-end straight is sampled.
TRAJ_CASES = [c for c in CASES if math.dist(c[0][:2], c[1][:2]) < 3 * R][:40]


def _traj(q0, q1, r):
    return dubins_trajectory(q0, q1, r, SPEED, N, DT), dubins_shortest(q0, q1, r)


def test_trajectory_shape_and_start():
    for q0, q1, r in TRAJ_CASES:
        tr, _ = _traj(q0, q1, r)
        assert tr.shape == (N + 1, 3)
        assert np.array_equal(tr[0], q0)


def test_trajectory_spacing_is_arc_length():
    m = 64  # sub-samples per step: polyline error ~ (w dt / m)^2 / 24 ~ 1e-8 relative
    for q0, q1, r in TRAJ_CASES[:10]:
        tr, _ = _traj(q0, q1, r)
        chords = np.hypot(*np.diff(tr[:, :2], axis=0).T)
        # A chord is at most the arc and at least the chord of a max-curvature arc.
        assert np.all(chords <= SPEED * DT * (1 + 1e-12))
        assert np.all(chords >= 2 * r * math.sin(SPEED * DT / (2 * r)) * (1 - 1e-12))
        fine = dubins_trajectory(q0, q1, r, SPEED, N * m, DT / m)
        assert np.array_equal(fine[::m], tr)
        seg = np.hypot(*np.diff(fine[:, :2], axis=0).T).reshape(N, m).sum(axis=1)
        assert np.allclose(seg, SPEED * DT, rtol=1e-6, atol=0)


def test_trajectory_heading_continuity_and_final_straight():
    n_past = 0
    for q0, q1, r in TRAJ_CASES:
        tr, path = _traj(q0, q1, r)
        assert np.all(np.abs(np.diff(tr[:, 2])) <= SPEED / r * DT + 1e-9)
        end = dubins_pose_at(q0, path, path.length)
        past = SPEED * DT * np.arange(N + 1) > path.length
        n_past += past.sum()
        ahead = SPEED * DT * np.arange(N + 1)[past] - path.length
        assert np.allclose(tr[past, 2], end[2], atol=1e-12)
        expect = end[:2] + ahead[:, None] * np.array([math.cos(end[2]), math.sin(end[2])])
        assert np.allclose(tr[past, :2], expect, atol=1e-6, rtol=0)
    assert n_past > 0


def test_trajectory_matches_pose_at():
    for q0, q1, r in TRAJ_CASES[:10]:
        tr, path = _traj(q0, q1, r)
        ref = np.array([dubins_pose_at(q0, path, SPEED * DT * k) for k in range(N + 1)])
        assert np.allclose(tr, ref, atol=1e-9, rtol=0)


def _integrate(q0, u, exact: bool):
    """Roll the unicycle with turn rate u[k] held over each step.

    exact=True integrates each step exactly (arc of rate u[k]); exact=False is the paper's
    forward Euler x += v cos(sigma) dt.
    """
    x = np.empty((len(u) + 1, 3))
    x[0] = q0
    for k, uk in enumerate(u):
        h, hn = x[k, 2], x[k, 2] + uk * DT
        if exact and abs(uk) > 1e-15:
            dx, dy = SPEED / uk * (math.sin(hn) - math.sin(h)), -SPEED / uk * (math.cos(hn) - math.cos(h))
        else:
            dx, dy = SPEED * DT * math.cos(h), SPEED * DT * math.sin(h)
        x[k + 1] = x[k, 0] + dx, x[k, 1] + dy, hn
    return x


def test_turn_rates_reproduce_trajectory():
    for q0, q1, r in TRAJ_CASES:
        tr, path = _traj(q0, q1, r)
        u = turn_rates_along(path, SPEED, N, DT)
        w = SPEED / r
        assert u.shape == (N,) and np.all(np.abs(u) <= w + 1e-12)
        # Exact step integration differs only on the <= 3 steps that straddle a segment
        # switch, where a mean rate replaces a piecewise one: each costs at most
        # v |dw| dt^2 / 8, with |dw| <= 2w, so the total is <= 5/8 v w dt^2 (~1.3 m here).
        ex = _integrate(q0, u, exact=True)
        assert np.allclose(ex[:, 2], tr[:, 2], atol=1e-9)
        assert np.max(np.hypot(*(ex[:, :2] - tr[:, :2]).T)) <= 5 / 8 * SPEED * w * DT**2 + 1e-6
        # Forward Euler is first order: on an arc every step errs by ~v dt * (w dt / 2),
        # rotating with the heading, so an arc accumulates at most ~v dt (~62 m), whatever
        # its length; allow v dt per arc flown, plus the switch-step term above.
        eu = _integrate(q0, u, exact=False)
        n_arcs = sum(1 for c, ell in zip(path.word, path.lengths) if c != "S" and ell > 0)
        tol = 1.05 * n_arcs * SPEED * DT + 5 / 8 * SPEED * w * DT**2 + 1e-6
        assert np.allclose(eu[:, 2], tr[:, 2], atol=1e-9)
        assert np.max(np.hypot(*(eu[:, :2] - tr[:, :2]).T)) <= tol


def test_turn_rates_are_the_sampled_headings_differences():
    """turn_rates_along takes the headings without the positions: the same numbers as sampling
    the path's poses and differencing their headings."""
    rng = np.random.default_rng(3)
    for _ in range(50):
        q0 = (*rng.uniform(-5e3, 5e3, 2), rng.uniform(-4, 4))
        q1 = (*rng.uniform(-2e4, 2e4, 2), rng.uniform(-4, 4))
        path = dubins_shortest(q0, q1, 1800.0)
        sampled = np.diff(sample_path((0.0, 0.0, 0.0), path, SPEED, 150, 1.0)[:, 2])
        np.testing.assert_array_equal(turn_rates_along(path, SPEED, 150, 1.0), sampled)


def test_the_first_turn_rate_alone_is_the_first_of_the_sampled_ones_bit_for_bit():
    """A route follower's command (``turn_rates_along(..., 1)``, scalar arithmetic) is the first
    element of the array form, to the last bit: random paths, paths straight ahead (zero arcs),
    a first arc ending exactly at the first sample, and CCC words at short range."""
    rng = np.random.default_rng(5)
    paths = [dubins_shortest(q0, q1, r) for q0, q1, r in CASES]
    for _ in range(300):
        q0 = (*rng.uniform(-5e3, 5e3, 2), rng.uniform(-4, 4))
        ahead = (q0[0] + 2e4 * math.cos(q0[2]), q0[1] + 2e4 * math.sin(q0[2]), q0[2])
        paths.append(dubins_shortest(q0, ahead, R))
    paths.append(DubinsPath("LSR", (SPEED, 100.0, 50.0), R))  # the first arc ends at s = SPEED * 1 s
    paths.append(DubinsPath("RLR", (0.0, 0.0, 0.0), R))
    for path in paths:
        for speed, dt in ((SPEED, 1.0), (72.0, 0.5), (SPEED, 30.0)):
            one = turn_rates_along(path, speed, 1, dt)
            assert one.shape == (1,) and one[0] == turn_rates_along(path, speed, 2, dt)[0], (path, speed, dt)


def test_the_shortest_path_is_the_shortest_word():
    rng = np.random.default_rng(4)
    for _ in range(100):
        q0 = (*rng.uniform(-5e3, 5e3, 2), rng.uniform(-4, 4))
        q1 = (*rng.uniform(-2e4, 2e4, 2), rng.uniform(-4, 4))
        words = [p for w in WORDS if (p := dubins_word(q0, q1, 1800.0, w)) is not None]
        best = min(words, key=lambda p: p.length)
        got = dubins_shortest(q0, q1, 1800.0)
        assert (got.word, got.lengths) == (best.word, best.lengths)


def test_route_reference_interpolation_is_numpys():
    from agent.mpc_logic import _interp_rows

    rng = np.random.default_rng(1)
    for n in (5, 50, 720):
        P = np.cumsum(rng.normal(size=(n, 3)) * 1000, axis=0)
        for s0 in [*rng.uniform(0, n + 3, 50), 0.0, n - 1.0, n - 2.0]:
            idx = s0 + np.arange(121)
            ref = np.stack([np.interp(idx, np.arange(n), P[:, c]) for c in range(3)], axis=1)
            np.testing.assert_array_equal(_interp_rows(P, idx), ref)


def test_intent_turn_rates_and_states_are_intent_paths_bit_for_bit():
    from agent.prediction import intent_path, intent_states, intent_turn_rates
    from agent.types import Pose

    rng = np.random.default_rng(7)
    for _ in range(200):
        pose = Pose(*rng.uniform(-8000, 8000, 2), rng.uniform(-4, 4))
        wp = None if rng.random() < 0.1 else Pose(*rng.uniform(-8000, 8000, 2), rng.uniform(-4, 4))
        n = int(rng.integers(1, 130))
        states, u = intent_path(pose, wp, 61.7, math.radians(2.0), n)
        assert np.array_equal(intent_turn_rates(pose, wp, 61.7, math.radians(2.0), n), u)
        assert np.array_equal(intent_states(pose, wp, 61.7, math.radians(2.0), n), states)


def _plan_positions_interpolated(t0, pdt, xy, times):
    """plan_positions' general form (interpolation, straight past the end), for any times."""
    s = (times - t0) / pdt
    n = len(xy)
    si = np.clip(s, 0.0, n - 1)
    i0 = np.minimum(np.floor(si).astype(int), n - 2)
    f = (si - i0)[:, None]
    out = xy[i0] * (1 - f) + xy[i0 + 1] * f
    beyond = s > n - 1
    out[beyond] = xy[-1] + (s[beyond] - (n - 1))[:, None] * (xy[-1] - xy[-2])
    return out


@pytest.mark.parametrize("offset", [-3.0, 0.0, 1.0, 5.0, 118.0, 0.5, 1e-9])
def test_plan_positions_on_and_off_the_plans_grid_equal_the_interpolation(offset):
    from agent.prediction import plan_positions

    rng = np.random.default_rng(3)
    xy = np.cumsum(rng.normal(0.0, 60.0, (121, 2)), axis=0)
    times = 40.0 + offset + np.arange(121.0)  # on the grid for integer offsets: the fast path
    got = plan_positions(40.0, 1.0, xy, times)
    assert np.array_equal(got, _plan_positions_interpolated(40.0, 1.0, xy, times))


def test_mpc_allclose_is_numpys():
    from agent.mpc_logic import _allclose

    rng = np.random.default_rng(5)
    for _ in range(500):
        a = rng.normal(0.0, 0.03, int(rng.integers(1, 15)))
        b = a + rng.choice([0.0, 1e-10, 1e-9, 2e-9, 1e-6]) * rng.normal(size=a.size)
        assert _allclose(a, b, atol=1e-9) == np.allclose(a, b, atol=1e-9)
