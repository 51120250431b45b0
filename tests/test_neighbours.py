"""The neighbour filter (agent/neighbours.py): what it drops could not have been a conflict."""
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import agent.mpc_logic as mpc_logic
from agent.mpc import rollout
from agent.mpc_logic import MpcLogic, logic_config
from agent.neighbours import clear_of_reference, may_conflict, near_neighbours, plan_speed, reach_m
from agent.passing_side import extend_straight
from agent.prediction import predict_track
from agent.types import OwnState, Pose, Track, TrackPlan
from bus_schemas.logic_settings import MpcSettings
from bus_schemas.vocabulary import MAX_TURN_RATE_RAD

V = 61.7  # m/s, 120 kt
NORTH = math.pi / 2


def _logic() -> MpcLogic:
    cfg = logic_config(MpcSettings(), MAX_TURN_RATE_RAD, "predict", 1.0)
    return MpcLogic(1, V, [Pose(0.0, 80_000.0, NORTH)], cfg, Pose(0.0, 0.0, NORTH))


def _own() -> OwnState:
    return OwnState(t=0.0, x=0.0, y=0.0, sigma=NORTH, speed=V)


def test_the_reach_is_the_radius_plus_what_both_can_close():
    assert reach_m(60.0, 70.0, 300.0, 5000.0) == pytest.approx(5000.0 + 130.0 * 300.0)
    assert reach_m(60.0, 70.0, 300.0, 5000.0, age_s=2.0) == pytest.approx(5000.0 + 60 * 300.0 + 70.0 * 302.0)
    own = _own()
    edge = reach_m(V, 70.0, 300.0, 5000.0)
    assert may_conflict(own, Track(2, 0.0, edge - 1.0, 0.0, 70.0, 0.0), 300.0, 5000.0)
    assert not may_conflict(own, Track(2, 0.0, edge + 1.0, 0.0, 70.0, 0.0), 300.0, 5000.0)


def test_a_plan_faster_than_the_sensed_speed_widens_the_reach():
    xy = np.stack([np.zeros(5), 90.0 * np.arange(5)], axis=1)  # 90 m/s
    tr = Track(2, 0.0, 0.0, 40_000.0, 0.0, 50.0, plan=TrackPlan(0.0, 1.0, xy))
    assert plan_speed(tr) == pytest.approx(90.0)
    edge_sensed = reach_m(V, 50.0, 300.0, 5000.0)
    far = Track(2, 0.0, 0.0, edge_sensed + 100.0, 0.0, 50.0, plan=TrackPlan(0.0, 1.0, xy))
    assert may_conflict(_own(), far, 300.0, 5000.0)
    farther = Track(3, 0.0, 0.0, reach_m(V, 90.0, 300.0, 5000.0) + 100.0, 0.0, 50.0, plan=TrackPlan(0.0, 1.0, xy))
    assert near_neighbours(_own(), [far, farther], 300.0, 5000.0) == [far]
    assert near_neighbours(_own(), [far, farther], 300.0, 5000.0, keep={3}) == [far, farther]  # a kept side


def test_a_far_aircraft_flying_away_that_turns_in_is_kept_and_found_a_threat():
    # 25 km ahead, flying away north at 120 kt: its waypoint lies 20 km behind the own aircraft, so its
    # intent path turns about (90 s at 2 deg/s, 4.1 km aside) and comes back head-on
    tr = Track(2, 0.0, 0.0, 25_000.0, 0.0, V, waypoint=Pose(0.0, -20_000.0, -NORTH))
    assert (tr.y - 0.0) * tr.vy > 0.0  # opening now
    d = _logic().decide(_own(), [tr])
    assert 2 in d.info["predictions"] and d.info["threats"] == [2]


def test_an_aircraft_beyond_the_reach_is_not_even_predicted():
    far = Track(3, 0.0, 0.0, 150_000.0, 0.0, -V, waypoint=Pose(0.0, -20_000.0, -NORTH))
    near = Track(2, 0.0, 0.0, 25_000.0, 0.0, -V, waypoint=Pose(0.0, -20_000.0, -NORTH))
    d = _logic().decide(_own(), [near, far])
    assert set(d.info["predictions"]) == {2}


@st.composite
def _tracks(draw):
    """A neighbour anywhere out to 1.3x the farthest reach, any heading and speed, sensed up to 2 s
    ago, with or without a route waypoint and a plan of random turns within the limit."""
    look = 300.0  # s: the sided MPC's detection length (N = 300; 2 x 120 s < 300 s)
    r = draw(st.floats(0.0, 1.3 * reach_m(V, 80.0, look, 5400.0, 2.0)))
    bearing, heading = draw(st.floats(-math.pi, math.pi)), draw(st.floats(-math.pi, math.pi))
    speed = draw(st.floats(30.0, 80.0))
    age = draw(st.floats(0.0, 2.0))
    x, y = r * math.cos(bearing), r * math.sin(bearing)
    wp = None
    if draw(st.booleans()):
        wx, wy = draw(st.floats(-60_000, 60_000)), draw(st.floats(-60_000, 60_000))
        wp = Pose(wx, wy, draw(st.floats(-math.pi, math.pi)))
    plan = None
    if draw(st.booleans()):
        u = np.array(draw(st.lists(st.floats(-MAX_TURN_RATE_RAD, MAX_TURN_RATE_RAD), min_size=301, max_size=301)))
        plan_v = draw(st.floats(30.0, 80.0))
        xy = rollout(np.array([x, y, heading]), u, plan_v)[:, :2]
        plan = TrackPlan(-age, 1.0, xy)
    return Track(2, -age, x, y, speed * math.cos(heading), speed * math.sin(heading), wp, plan)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(tr=_tracks())
def test_the_filter_never_drops_a_neighbour_the_full_set_finds_in_conflict(tr):
    filtered = _logic().decide(_own(), [tr])
    saved = mpc_logic.near_neighbours, mpc_logic.clear_of_reference
    mpc_logic.near_neighbours = lambda own, tracks, *a, **k: list(tracks)  # the full set: all predicted
    mpc_logic.clear_of_reference = lambda ref, t, dt, tracks, radius: [False] * len(tracks)
    try:
        full = _logic().decide(_own(), [tr])
    finally:
        mpc_logic.near_neighbours, mpc_logic.clear_of_reference = saved
    assert full.info["threats"] == filtered.info["threats"]
    assert np.array_equal(full.plan_u, filtered.plan_u) and full.turn_rate == filtered.turn_rate
    # the array form keeps what the one-track test keeps
    assert (near_neighbours(_own(), [tr], 300.0, 5400.0) == [tr]) == may_conflict(_own(), tr, 300.0, 5400.0)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(tr=_tracks(), turns=st.lists(st.floats(-MAX_TURN_RATE_RAD, MAX_TURN_RATE_RAD), min_size=300, max_size=300))
def test_a_neighbour_clear_of_the_reference_has_no_prediction_within_the_radius(tr, turns):
    # any own reference (random turns from the own aircraft), the neighbour predicted both ways
    # (its plan, its intent path) and extended to the reference's 301 samples, as the MPC does
    ref = rollout(np.array([0.0, 0.0, NORTH]), np.array(turns), V)
    radius = 5400.0
    clear = clear_of_reference(ref, 0.0, 1.0, [tr], radius)[0]
    closest = min(float(np.min(np.hypot(*(ref[:, :2] - extend_straight(
        predict_track(tr, 0.0, MAX_TURN_RATE_RAD, 150, 1.0, use_plan=use), 2.0)).T)))
                  for use in (True, False))
    if clear:
        assert closest > radius
    # and the bound is the reach of near_neighbours along the reference: clear of the own position's
    # reach means clear of the reference at its first sample
    if not may_conflict(_own(), tr, 0.0, radius):
        assert np.hypot(tr.x, tr.y) > radius


def test_clear_of_reference_keeps_one_that_turns_onto_the_reference_and_drops_one_that_cannot_reach_it():
    ref = rollout(np.array([0.0, 0.0, NORTH]), np.zeros(300), V)  # 18.5 km north
    # 14 km east, flying away east, its waypoint 20 km west: it turns back and crosses the reference
    back = Track(2, 0.0, 14_000.0, 12_000.0, V, 0.0, waypoint=Pose(-20_000.0, 12_000.0, math.pi))
    # 45 km east at the same speed: in 300 s it covers 18.5 km, never within 5.4 km of the reference
    away = Track(3, 0.0, 45_000.0, 9_000.0, V, 0.0)
    assert clear_of_reference(ref, 0.0, 1.0, [back, away], 5400.0) == [False, True]
    d = min(np.min(np.hypot(*(ref[:, :2] - predict_track(back, 0.0, MAX_TURN_RATE_RAD, 300, 1.0)).T)), 1e9)
    assert d < 5400.0  # the one kept does come within the radius
