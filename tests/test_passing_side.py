"""Passing-side rules: both aircraft of a pair pick the same relative side, from the same geometry."""
import math

import numpy as np
import pytest

from agent import passing_side as ps
from agent.prediction import straight

RHO = 1.8 * 1852.0
V = 61.7


def _pair(rel_track_deg, t_before=200.0, n=240):
    """Both on straight tracks that meet at the origin after t_before seconds."""
    s1 = math.radians(90.0)
    s2 = math.radians(90.0 - rel_track_deg)
    a = straight(-V * t_before * math.cos(s1), -V * t_before * math.sin(s1), s1, V, n)
    b = straight(-V * t_before * math.cos(s2), -V * t_before * math.sin(s2), s2, V, n)
    return a, b


@pytest.mark.parametrize("rel", [45.0, 90.0, 135.0, 180.0, -90.0])
def test_both_aircraft_choose_the_same_relative_side(rel):
    a, b = _pair(rel)
    k, d = ps.closest_approach(a, b)
    assert d < 1.0
    gw_a = ps.gives_way(a[0, :2], a[1, :2] - a[0, :2], b[0, :2], b[1, :2] - b[0, :2], 1, 2)
    gw_b = ps.gives_way(b[0, :2], b[1, :2] - b[0, :2], a[0, :2], a[1, :2] - a[0, :2], 2, 1)
    assert gw_a != gw_b  # exactly one gives way
    oa = ps.choose_orientation(a, b, k, gw_a)
    ob = ps.choose_orientation(b, a, k, gw_b)
    na = oa * ps._left_normal(ps.relative_track(a, b, k))
    nb = ob * ps._left_normal(ps.relative_track(b, a, k))
    # r_ab = -r_ba, so agreement means n_b = -n_a
    np.testing.assert_allclose(nb, -na, atol=1e-9)


def test_give_way_passes_behind_and_head_on_turns_right():
    a, b = _pair(90.0)  # AC1 north-bound, AC2 east-bound from the west: AC2 has AC1 on its right
    k, _ = ps.closest_approach(b, a)
    assert ps.gives_way(b[0, :2], b[1, :2] - b[0, :2], a[0, :2], a[1, :2] - a[0, :2], 2, 1)
    o = ps.choose_orientation(b, a, k, True)
    n = o * ps._left_normal(ps.relative_track(b, a, k))
    assert float(n @ (a[1, :2] - a[0, :2])) < 0  # r = p2 - p1 points against AC1's velocity: behind
    h1, h2 = _pair(180.0)
    k, _ = ps.closest_approach(h2, h1)
    o = ps.choose_orientation(h2, h1, k, True)
    n = o * ps._left_normal(ps.relative_track(h2, h1, k))
    v2 = h2[1, :2] - h2[0, :2]
    right_of_v2 = np.array([v2[1], -v2[0]])
    assert float(n @ right_of_v2) > 0  # head-on: the own aircraft ends up to its right


def test_side_rows_band_and_funnel():
    a, b = _pair(180.0, t_before=100.0, n=120)
    k, _ = ps.closest_approach(a, b)
    choice = ps.SideChoice(-1, 0.0, ps.relative_track(a, b, k))
    n, h = ps.side_rows(a, b, choice, RHO)
    along = (a[:, :2] - b[:, :2]) @ choice.t_hat
    band = RHO * (1 + ps.WINDOW_MARGIN)
    inside = np.abs(along) <= band
    assert np.all(h[inside] == pytest.approx(RHO + ps.SIDE_BUFFER))
    ramp = (along < -band) & (along >= -band - ps.FUNNEL * RHO)
    assert ramp.any() and np.all((h[ramp] > 0) & (h[ramp] < RHO + ps.SIDE_BUFFER))
    assert np.all(np.isnan(h[~inside & ~ramp]))
    # a relative path that holds rho on the chosen side satisfies every active row
    shifted = a[:, :2] + n * (RHO + ps.SIDE_BUFFER)
    act = np.isfinite(h)
    assert np.all((shifted - b[:, :2])[act] @ n >= h[act] - 1e-6)
    # a share of rho lowers every active row
    _, h_half = ps.side_rows(a, b, choice, RHO, required=0.5 * RHO)
    assert np.all(h_half[act] < h[act])


def test_band_slack_sees_only_the_band_not_the_funnel():
    a, b = _pair(180.0, t_before=100.0, n=120)
    k, _ = ps.closest_approach(a, b)
    choice = ps.SideChoice(-1, 0.0, ps.relative_track(a, b, k))
    _, h = ps.side_rows(a, b, choice, RHO, funnel=3.0)
    full = h >= RHO + ps.SIDE_BUFFER
    ramp = np.isfinite(h) & ~full
    assert full.any() and ramp.any() and not full[0]
    slack = np.zeros(len(h) - 1)  # per step 1..N
    slack[ramp[1:]] = 400.0  # a funnel the plan cannot meet yet
    assert ps.band_slack(slack, h, RHO) == 0.0
    i = int(np.nonzero(full)[0][3])
    slack[i - 1] = 75.0  # step i of the band
    assert ps.band_slack(slack, h, RHO) == 75.0
    assert ps.band_slack(slack, np.full(len(h), np.nan), RHO) == 0.0  # no row at all


def test_memory_keeps_side_then_releases_once_passed():
    a, b = _pair(90.0, t_before=150.0)
    mem = ps.PassingSideMemory(RHO)
    c = mem.update(0.0, 2, a, b, True, a[0, :2] - b[0, :2])
    assert c is not None
    again = mem.update(1.0, 2, a, b, True, a[0, :2] - b[0, :2])
    assert again is c  # kept
    far_past = c.t_hat * RHO * 3
    assert mem.update(400.0, 2, a, b, True, far_past) is None  # passed: released


def _orientation_normal(c: ps.SideChoice) -> np.ndarray:
    return c.orientation * ps._left_normal(c.t_hat)


@pytest.mark.parametrize("rel", [45.0, 90.0, 135.0])
def test_side_chosen_before_the_plan_arrives_is_chosen_again_by_the_pair_rule(rel):
    # A conflict seen at the first tick, before either aircraft has the other's plan: each takes the
    # other for unequipped and gives way, so both pass behind each other (sides that disagree).
    a, b = _pair(rel, t_before=150.0)
    m1, m2 = ps.PassingSideMemory(RHO), ps.PassingSideMemory(RHO)
    c1 = m1.update(0.0, 2, a, b, True, a[0, :2] - b[0, :2])
    c2 = m2.update(0.0, 1, b, a, True, b[0, :2] - a[0, :2])
    assert not np.allclose(_orientation_normal(c2), -_orientation_normal(c1))  # disagree
    # the plans arrive: the pair rule decides who gives way, and both sides agree
    gw1 = ps.gives_way(a[1, :2], a[2, :2] - a[1, :2], b[1, :2], b[2, :2] - b[1, :2], 1, 2)
    gw2 = ps.gives_way(b[1, :2], b[2, :2] - b[1, :2], a[1, :2], a[2, :2] - a[1, :2], 2, 1)
    c1 = m1.update(1.0, 2, a[1:], b[1:], gw1, a[1, :2] - b[1, :2], cooperative=True)
    c2 = m2.update(1.0, 1, b[1:], a[1:], gw2, b[1, :2] - a[1, :2], cooperative=True)
    assert c1.cooperative and c2.cooperative
    np.testing.assert_allclose(_orientation_normal(c2), -_orientation_normal(c1), atol=1e-9)
    # and once chosen by the pair rule, the side is kept
    assert m1.update(2.0, 2, a[2:], b[2:], not gw1, a[2, :2] - b[2, :2], cooperative=True) is c1
