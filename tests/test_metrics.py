"""Hand-worked checks of world.metrics against the definitions in domain-notes.md."""
from __future__ import annotations

import json
import math
import warnings

import numpy as np
import pytest

from world import metrics as m
from world.metrics import (
    DO365_EN_ROUTE,
    NMAC,
    RunMetrics,
    additional_flight_distance,
    aggregate_row,
    hmd,
    horizontal_separation,
    horizontal_wcv,
    nmac,
    path_length,
    score_run,
    vertical_wcv,
    well_clear_violation,
)

DMOD = 1219.2


def _wcv(s, v) -> bool:
    """Scalar horizontal WCV with every numpy warning turned into an error."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with np.errstate(all="raise"):
            out = horizontal_wcv(np.array(s, float), np.array(v, float))
    assert out.shape == ()
    return bool(out)


def _headon_range_for_tau(tau: float, w: float) -> float:
    """Range d of a head-on pair closing at w m/s (HMD = 0) whose modified tau is ``tau``.

    s = (d, 0), v = (-w, 0): tau = (DMOD^2 - d^2)/(-d w)  =>  d^2 - tau w d - DMOD^2 = 0.
    """
    return (tau * w + math.sqrt((tau * w) ** 2 + 4 * DMOD**2)) / 2


# --- constants ----------------------------------------------------------------------------------
def test_thresholds_are_exact_conversions():
    assert DO365_EN_ROUTE.DMOD == pytest.approx(1219.2, abs=1e-9)
    assert DO365_EN_ROUTE.HMD_STAR == pytest.approx(1219.2, abs=1e-9)
    assert DO365_EN_ROUTE.TAUMOD == 35.0
    assert DO365_EN_ROUTE.ZTHR == pytest.approx(137.16, abs=1e-9)
    assert NMAC.horizontal == pytest.approx(152.4, abs=1e-9)
    assert NMAC.vertical == pytest.approx(30.48, abs=1e-9)
    with pytest.raises(Exception):
        DO365_EN_ROUTE.DMOD = 1.0  # frozen


# --- horizontal WCV edge cases ----------------------------------------------------------------------
def test_diverging_inside_dmod_is_violation():
    assert _wcv([1000.0, 0.0], [100.0, 0.0])  # s.v > 0, |s| < DMOD


def test_diverging_outside_dmod_is_not_violation_even_with_zero_hmd():
    # Moving straight apart: HMD (unclipped, t_cpa < 0) is 0, but s.v > 0 so there is no tau.
    assert m.horizontal_miss_distance(np.array([1300.0, 0.0]), np.array([100.0, 0.0])) == 0.0
    assert not _wcv([1300.0, 0.0], [100.0, 0.0])


def test_zero_relative_velocity_inside_and_outside_dmod():
    assert _wcv([1000.0, 0.0], [0.0, 0.0])
    assert _wcv([0.0, 0.0], [0.0, 0.0])
    assert not _wcv([1300.0, 0.0], [0.0, 0.0])
    assert not _wcv([0.0, 5000.0], [0.0, 0.0])


def test_range_exactly_dmod_is_violation():
    assert _wcv([DMOD, 0.0], [100.0, 0.0])  # "<=", even while diverging
    assert _wcv([0.0, DMOD], [0.0, 0.0])


@pytest.mark.parametrize("w", [50.0, 123.4, 300.0])
def test_tau_just_under_and_over_taumod(w):
    d_in = _headon_range_for_tau(34.9, w)
    d_out = _headon_range_for_tau(35.1, w)
    assert d_in > DMOD and d_out > DMOD
    tau_in = m.modified_tau(np.array([d_in, 0.0]), np.array([-w, 0.0]))
    tau_out = m.modified_tau(np.array([d_out, 0.0]), np.array([-w, 0.0]))
    assert tau_in == pytest.approx(34.9, abs=1e-9)
    assert tau_out == pytest.approx(35.1, abs=1e-9)
    assert _wcv([d_in, 0.0], [-w, 0.0])
    assert not _wcv([d_out, 0.0], [-w, 0.0])


def test_hmd_just_under_and_over_hmd_star():
    # s = (500, y), v = (-100, 0): closing, HMD = y, |s| > DMOD, tau_mod = (|s|^2 - DMOD^2)/(500*100) < 35.
    for y, expected in ((1219.1, True), (1219.3, False)):
        s, v = np.array([500.0, y]), np.array([-100.0, 0.0])
        assert np.linalg.norm(s) > DMOD
        assert m.horizontal_miss_distance(s, v) == pytest.approx(y, abs=1e-9)
        tau = m.modified_tau(s, v)
        assert 0 < tau < 35
        assert _wcv(s, v) is expected


def test_tau_undefined_when_not_closing():
    s = np.array([[2000.0, 0.0], [2000.0, 0.0], [0.0, 2000.0]])
    v = np.array([[100.0, 0.0], [0.0, 100.0], [0.0, 0.0]])  # diverging, tangent (s.v = 0), still
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert np.all(np.isnan(m.modified_tau(s, v)))
        # Tangent pass at 2000 m: HMD = 2000 > HMD* anyway; none is a violation.
        assert not horizontal_wcv(s, v).any()


def test_tcpa_hand_worked():
    s = np.array([3000.0, 400.0])
    v = np.array([-100.0, 0.0])
    assert m.horizontal_tcpa(s, v) == pytest.approx(30.0)
    assert m.horizontal_miss_distance(s, v) == pytest.approx(400.0)
    assert m.horizontal_tcpa(s, np.zeros(2)) == 0.0
    assert m.horizontal_miss_distance(s, np.zeros(2)) == pytest.approx(np.hypot(3000, 400))


def test_horizontal_wcv_is_vectorised_and_broadcasts():
    s = np.array([[1000.0, 0.0], [1300.0, 0.0], [1300.0, 0.0], [5000.0, 0.0]])
    v = np.array([[100.0, 0.0], [100.0, 0.0], [0.0, 0.0], [-200.0, 0.0]])
    # last: tau = (5000^2 - DMOD^2)/(5000*200) = 23.5 s, HMD 0 -> violation
    expected = np.array([True, False, False, True])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        np.testing.assert_array_equal(horizontal_wcv(s, v), expected)
        np.testing.assert_array_equal(horizontal_wcv(s.reshape(2, 2, 2), v.reshape(2, 2, 2)), expected.reshape(2, 2))
        # one velocity broadcast against many positions
        np.testing.assert_array_equal(horizontal_wcv(s, np.zeros(2)), [True, False, False, False])


# --- vertical WCV and combined ---------------------------------------------------------------------
def test_vertical_just_inside_and_outside_450ft():
    np.testing.assert_array_equal(
        vertical_wcv(np.array([137.1, -137.1, 137.16, 137.2, -137.2, 0.0])),
        [True, True, True, False, False, True],
    )


def test_well_clear_violation_needs_both():
    T = 3
    p_own = np.array([[0.0, 0.0, 2438.0]] * T)
    v_own = np.zeros((T, 3))
    p_int = np.array([[1000.0, 0.0, 2438.0], [1000.0, 0.0, 2438.0 + 137.2], [5000.0, 0.0, 2438.0]])
    v_int = np.zeros((T, 3))
    np.testing.assert_array_equal(well_clear_violation(p_own, v_own, p_int, v_int), [True, False, False])


def test_well_clear_violation_uses_relative_velocity_own_minus_intruder():
    # Intruder 3000 m east flying west at 100 m/s, own still: closing, tau = (3000^2-DMOD^2)/(3000*100) ~ 25 s.
    p_own = np.array([[0.0, 0.0, 0.0]])
    p_int = np.array([[3000.0, 0.0, 0.0]])
    v_int = np.array([[-100.0, 0.0, 0.0]])
    assert well_clear_violation(p_own, np.zeros((1, 3)), p_int, v_int)[0]
    # Same geometry, intruder flying east (away): no violation.
    assert not well_clear_violation(p_own, np.zeros((1, 3)), p_int, -v_int)[0]


# --- NMAC, HMD -------------------------------------------------------------------------------------
def test_nmac_thresholds_strict():
    p_own = np.zeros((5, 3))
    p_int = np.array(
        [
            [152.3, 0.0, 0.0],
            [152.5, 0.0, 0.0],
            [0.0, 152.3, 30.4],
            [0.0, 152.3, 30.5],
            [0.0, 152.4, 0.0],  # exactly 500 ft: not < 500 ft
        ]
    )
    np.testing.assert_array_equal(nmac(p_own, p_int), [True, False, True, False, False])


def test_hmd_of_crossing_straight_lines():
    # A flies north along x = 0, B east along y = 0, both at 60 m/s:
    # A(t) = (0, -3000 + 60 t), B(t) = (-4000 + 60 t, 0).
    # Relative r(t) = A - B = (4000 - 60 t, -3000 + 60 t); |r|^2 minimised at t = 7000/120 s,
    # where r = (500, 500): miss distance 500 sqrt(2). Sample at 1/12 s so t* is on the grid.
    t = np.arange(0, 120, 1 / 12)
    a = np.stack([np.zeros_like(t), -3000 + 60 * t, np.zeros_like(t)], axis=1)
    b = np.stack([-4000 + 60 * t, np.zeros_like(t), np.zeros_like(t)], axis=1)
    assert hmd(a, b) == pytest.approx(500 * math.sqrt(2), abs=1e-6)
    sep = horizontal_separation(a, b)
    assert sep.shape == t.shape
    assert sep[0] == pytest.approx(5000.0)


def test_horizontal_separation_ignores_altitude():
    a = np.array([[0.0, 0.0, 0.0]])
    b = np.array([[3.0, 4.0, 1000.0]])
    assert horizontal_separation(a, b)[0] == pytest.approx(5.0)


# --- path length and AFD ------------------------------------------------------------------------
def _straight(t, x0, y0, vx, vy, z=2438.0):
    return np.stack([x0 + vx * t, y0 + vy * t, np.full_like(t, z)], axis=1)


def test_path_length():
    p = np.array([[0, 0, 0], [3, 4, 100], [3, 10, -50]], float)
    assert path_length(p) == pytest.approx(11.0)  # horizontal only
    assert path_length(p[:1]) == 0.0


def test_afd_straight_run_equal_to_plan_is_zero():
    t = np.arange(601.0)
    plan = _straight(t, 0, 0, 0, 61.7)
    assert additional_flight_distance(plan.copy(), plan) == pytest.approx(0.0, abs=1e-9)


def test_afd_parallel_offset_path():
    # Flown 500 m to the east of the plan throughout, same speed: same distance flown, ends 500 m apart.
    t = np.arange(601.0)
    plan = _straight(t, 0, 0, 0, 61.7)
    actual = _straight(t, 500, 0, 0, 61.7)
    assert additional_flight_distance(actual, plan) == pytest.approx(500.0)


def test_afd_hand_worked_detour():
    # Plan: north at 100 m/s for 100 s (10 km). Actual, same speed: 30 s heading 60 deg right of
    # track (3000 m, displacement (2598.08, 1500)), 30 s back on the mirror leg (back on track at
    # y = 3000 m), then 40 s north. Same speed, so flown distances are equal (10 km each), and the
    # actual ends at y = 7000 m: AFD = 0 + 3000 m.
    dt = 1.0
    v = 100.0
    head = [math.radians(30.0)] * 30 + [math.radians(150.0)] * 30 + [math.radians(90.0)] * 40  # CCW from +x
    xy = [np.zeros(2)]
    for h in head:
        xy.append(xy[-1] + v * dt * np.array([math.cos(h), math.sin(h)]))
    actual = np.column_stack([np.array(xy), np.zeros(len(xy))])
    plan = _straight(np.arange(101.0), 0, 0, 0, v, z=0.0)
    assert actual[60, 0] == pytest.approx(0.0, abs=1e-9)
    assert actual[60, 1] == pytest.approx(3000.0)
    assert actual[-1, 1] == pytest.approx(7000.0)
    assert path_length(actual) == pytest.approx(10_000.0)
    assert additional_flight_distance(actual, plan) == pytest.approx(3000.0)


def test_afd_slower_path_counts_only_end_gap_and_length_difference():
    # Out-and-back on a stalled aircraft: plan moves 100 m/s north for 10 s (1000 m); the actual goes
    # 500 m east and 500 m back west. Lengths equal, ends 1000 m apart: AFD = 1000 m.
    plan = _straight(np.arange(11.0), 0, 0, 0, 100, z=0.0)
    x = np.concatenate([np.arange(0, 600, 100), np.arange(400, -100, -100)]).astype(float)
    actual = np.column_stack([x, np.zeros(11), np.zeros(11)])
    assert path_length(actual) == pytest.approx(1000.0)
    assert additional_flight_distance(actual, plan) == pytest.approx(1000.0)


def test_afd_requires_same_samples():
    with pytest.raises(ValueError):
        additional_flight_distance(np.zeros((3, 3)), np.zeros((4, 3)))


# --- score_run / aggregate_row ---------------------------------------------------------------------
def _head_on_run(offset: float, T: int = 121):
    """AC1 north from (offset, -3700); AC2 south from (0, +3700), both 61.7 m/s, co-altitude."""
    t = np.arange(float(T))
    p1 = _straight(t, offset, -3702.0, 0, 61.7)
    p2 = _straight(t, 0.0, 3702.0, 0, -61.7)
    v1 = np.tile([0.0, 61.7, 0.0], (T, 1))
    v2 = np.tile([0.0, -61.7, 0.0], (T, 1))
    return {1: p1, 2: p2}, {1: v1, 2: v2}


def test_score_run_head_on_collision_course():
    pos, vel = _head_on_run(0.0)
    r = score_run(pos, vel, planned=pos)
    assert r.ldwc and r.nmac
    assert r.hmd_m == pytest.approx(0.0, abs=1e-9)  # they meet at t = 60 s exactly
    assert r.afd_m == pytest.approx(0.0, abs=1e-9)
    # closing speed 123.4 m/s, range 7404 - 123.4 t; tau = (r^2 - DMOD^2)/(r*123.4) <= 35 first at
    # r <= 4640.6 m, i.e. t >= 22.4 s -> first violating sample 23.
    r23 = 7404 - 123.4 * 23
    assert (r23**2 - DMOD**2) / (r23 * 123.4) <= 35
    r22 = 7404 - 123.4 * 22
    assert (r22**2 - DMOD**2) / (r22 * 123.4) > 35
    assert r.first_ldwc_t == 23
    assert set(r.hmd_by_pair) == {"1-2"}
    assert r.pairs["1-2"].first_nmac_t is not None
    d = r.to_dict()
    json.dumps(d)  # plain types only
    assert d["afd_by_aircraft"] == {"1": 0.0, "2": 0.0}


def test_score_run_well_separated_and_afd_sum():
    pos, vel = _head_on_run(3000.0)  # parallel tracks 3000 m apart
    planned = {1: pos[1] - np.array([3000.0, 0.0, 0.0]), 2: pos[2]}
    r = score_run(pos, vel, planned)
    assert not r.ldwc and not r.nmac
    assert r.first_ldwc_t is None
    assert r.hmd_m == pytest.approx(3000.0)
    assert r.afd_by_aircraft == {1: pytest.approx(3000.0), 2: pytest.approx(0.0)}
    assert r.afd_m == pytest.approx(3000.0)


def test_score_run_three_aircraft_pairs():
    T = 5
    t = np.arange(float(T))
    pos = {
        1: _straight(t, 0, 0, 0, 0),
        2: _straight(t, 2000, 0, 0, 0),
        3: _straight(t, 0, 1000, 0, 0),
    }
    vel = {k: np.zeros((T, 3)) for k in pos}
    r = score_run(pos, vel, pos)
    assert set(r.hmd_by_pair) == {"1-2", "1-3", "2-3"}
    assert r.hmd_by_pair["1-3"] == pytest.approx(1000.0)
    assert r.hmd_m == pytest.approx(1000.0)
    assert r.ldwc and r.first_ldwc_t == 0 and not r.nmac
    assert not r.pairs["1-2"].ldwc


def test_score_run_rejects_mismatched_inputs():
    pos, vel = _head_on_run(0.0)
    with pytest.raises(ValueError):
        score_run(pos, {1: vel[1]}, pos)
    with pytest.raises(ValueError):
        score_run(pos, vel, {1: pos[1], 2: pos[2][:-1]})


def _rm(ldwc, nmac_, h, a):
    return RunMetrics(ldwc=ldwc, nmac=nmac_, hmd_m=h, afd_m=a, first_ldwc_t=None)


def test_aggregate_row_known_numbers():
    runs = [_rm(True, False, 1000.0, 100.0), _rm(False, False, 2000.0, 200.0),
            _rm(True, True, 3000.0, 600.0), _rm(False, False, 4000.0, 300.0)]
    row = aggregate_row(runs)
    assert row.n_runs == 4
    assert row.ldwc_pct == pytest.approx(50.0)
    assert row.nmac_pct == pytest.approx(25.0)
    assert row.hmd_mean == pytest.approx(2500.0)
    # sample SD (ddof=1): sqrt((1500^2 + 500^2 + 500^2 + 1500^2)/3) = sqrt(5e6/3)
    assert row.hmd_sd == pytest.approx(math.sqrt(5e6 / 3))
    assert row.afd_mean == pytest.approx(300.0)
    assert row.afd_sd == pytest.approx(math.sqrt((200**2 + 100**2 + 300**2 + 0) / 3))
    json.dumps(row.to_dict())


def test_aggregate_row_single_run_and_empty():
    row = aggregate_row([_rm(False, False, 3400.0, 2000.0)])
    assert row.hmd_sd == 0.0 and row.afd_sd == 0.0 and row.n_runs == 1
    assert row.hmd_mean == 3400.0
    with pytest.raises(ValueError):
        aggregate_row([])
