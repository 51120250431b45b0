"""Coordinated passing sides (agent/mpc_logic.py MpcLogic._coordinated; Intent.sides): an equipped
pair flies one half-plane, its leader's (the lower id), or the one side either of them chose."""
import math

import numpy as np
import pytest

from agent import passing_side as ps
from agent.core import AgentCore
from agent.mpc_logic import MpcLogic, logic_config
from agent.types import OwnState, Pose, Track, TrackPlan
from bus_schemas import codec
from bus_schemas import messages as msg
from bus_schemas.logic_settings import MpcSettings

DEG = math.pi / 180.0
V = 61.73
RHO = 3333.6


def _logic(ac_id: int, **kw) -> MpcLogic:
    settings = MpcSettings(variant="sided", horizon=120, **kw)
    return MpcLogic(ac_id, V, [Pose(18520.0, 0.0, 0.0)], logic_config(settings, 2.0 * DEG, "predict", 1.0),
                    Pose(-18520.0, 0.0, 0.0))


def _straight(x0, y0, vx, vy, t0=0.0, n=121) -> np.ndarray:
    k = np.arange(n)[:, None]
    return np.hstack([x0 + vx * k, y0 + vy * k])


def _track(ac_id, t, x, y, vx, vy, side=None) -> Track:
    """An equipped neighbour (it publishes a plan: straight on) announcing ``side`` against the own."""
    return Track(ac_id, t, x, y, vx, vy, None, TrackPlan(t, 1.0, _straight(x, y, vx, vy)), (), side=side)


def _choice(o, since, t_hat) -> ps.SideChoice:
    return ps.SideChoice(o, since, np.asarray(t_hat, dtype=float), True)


def _normal(c: ps.SideChoice) -> np.ndarray:
    return c.orientation * np.array([-c.t_hat[1], c.t_hat[0]])


# a crossing: the own aircraft east-bound at the origin, the neighbour north-bound 10 km south-east
OWN = OwnState(100.0, 0.0, 0.0, 0.0, V)
OWN_REF = _straight(0.0, 0.0, V, 0.0)
OTHER = (10_000.0, -10_000.0, 0.0, V)
OTHER_INTENT = _straight(10_000.0, -10_000.0, 0.0, V)


MINE_T = [0.6, -0.8]  # a relative track of the crossing (own minus other: about (1, -1)), as chosen here
THEIRS_T = (-0.8, 0.6)  # and as the neighbour chose it (other minus own)


def _side(logic, side_of_other):
    return logic._side(OWN, _track(2, 100.0, *OTHER, side=side_of_other), OWN_REF, OTHER_INTENT)


def test_sides_go_on_the_wire_and_a_bad_one_is_refused_by_name():
    side = msg.PassingSide(2, -1, 0.6, 0.8, 3.0)
    it = msg.Intent("r", 1, 5.0, 50.0, [], 0, None, [], sides=[side])
    assert codec.decode(codec.encode(it)).sides == [side]
    assert codec.decode(codec.encode(msg.Intent("r", 1, 5.0, 50.0, [], 0, None, []))).sides == []
    bad = {"neither side": msg.PassingSide(2, 0, 0.6, 0.8, 3.0),
           "not a unit vector": msg.PassingSide(2, 1, 0.6, 0.7, 3.0),
           "against itself": msg.PassingSide(1, 1, 0.6, 0.8, 3.0),
           "after the intent's time": msg.PassingSide(2, 1, 0.6, 0.8, 6.0)}
    for reason, s in bad.items():
        with pytest.raises(codec.EncodeError, match=reason):
            codec.encode(msg.Intent("r", 1, 5.0, 50.0, [], 0, None, [], sides=[s]))
    with pytest.raises(codec.EncodeError, match="two against one aircraft"):
        codec.encode(msg.Intent("r", 1, 5.0, 50.0, [], 0, None, [], sides=[side, side]))


def test_the_agent_reads_the_side_announced_against_it_only():
    cfg = msg.AgentConfig(run="r", ac_id=1, speed=V, z=2438.4, initial=msg.Waypoint(0.0, 0.0, 0.0),
                          route=[msg.Waypoint(1e4, 0.0, 0.0)], equipped=True, logic="mpc", policy="predict",
                          nominal_delay_s=1.0, max_turn_rate=2 * DEG, settings={"variant": "sided"})
    core = AgentCore(cfg)
    sides = [msg.PassingSide(3, 1, 1.0, 0.0, 4.0), msg.PassingSide(1, -1, 0.0, 1.0, 5.0)]
    core.on_intent(msg.Intent("r", 2, 9.0, V, [msg.Waypoint(0.0, 0.0, 0.0)], 0, None, [], sides=sides))
    obs = msg.Observation("r", 1, 2, 10.0, 500.0, 0.0, 2438.4, -V, 0.0)
    assert core.tracks(10.0, [obs])[0].side == (-1, 0.0, 1.0, 5.0)
    core.on_intent(msg.Intent("r", 2, 9.5, V, [msg.Waypoint(0.0, 0.0, 0.0)], 0, None, [], sides=sides[:1]))
    assert core.tracks(10.0, [obs])[0].side is None


def test_a_follower_with_no_side_or_the_other_way_round_takes_the_others_half_plane():
    b = _logic(3)  # id 3 follows neighbour 2
    b.sides.choices[2] = _choice(-1, 50.0, MINE_T)  # its own, chosen first
    c = _side(b, (1, *THEIRS_T, 90.0))  # the neighbour's, the other way round, chosen later
    assert c.adopted and c.orientation == 1 and c.since == 90.0
    # the same half-plane seen from here: the normal reversed (the relative position is reversed too)
    assert np.allclose(_normal(c), -_normal(_choice(1, 90.0, THEIRS_T)))
    assert b.passing_sides() == []  # a side taken from the other is not announced back
    none_yet = _logic(3)
    assert _side(none_yet, (1, *THEIRS_T, 90.0)).adopted


def test_the_pairs_leader_keeps_its_side_and_takes_one_only_when_it_has_none():
    a = _logic(1)  # id 1 leads against neighbour 2
    mine = _choice(-1, 90.0, MINE_T)
    a.sides.choices[2] = mine
    assert _side(a, (1, *THEIRS_T, 50.0)) is mine  # kept, even against a side chosen earlier
    assert a.passing_sides() == [(2, -1, 0.6, -0.8, 90.0)]
    assert _side(_logic(1), (1, *THEIRS_T, 50.0)).adopted  # with none of its own it takes the other's


def test_a_side_the_same_way_round_is_kept():
    b = _logic(3)
    mine = _choice(1, 90.0, MINE_T)
    b.sides.choices[2] = mine
    assert _side(b, (1, *THEIRS_T, 50.0)) is mine


def test_a_side_taken_follows_the_others_switch():
    b = _logic(3)
    taken = _side(b, (1, *THEIRS_T, 50.0))
    assert taken.adopted and taken.orientation == 1
    assert _side(b, (1, *THEIRS_T, 50.0)) is taken  # unchanged: kept as it is
    switched = _side(b, (-1, *THEIRS_T, 120.0))  # the other switched its side at 120 s
    assert switched.adopted and switched.orientation == -1 and switched.since == 120.0


def test_a_conflict_this_aircraft_ended_is_not_taken_again_from_the_other():
    b = _logic(3)
    far_ref = _straight(0.0, 50_000.0, V, 0.0)  # its reference is now far from the neighbour's intent
    b.sides.choices[2] = _choice(1, 40.0, MINE_T)
    tr = _track(2, 100.0, *OTHER, side=(1, *THEIRS_T, 40.0))
    assert b._side(OWN, tr, far_ref, OTHER_INTENT) is None  # ended here (released by distance)
    assert b._side(OWN, tr, far_ref, OTHER_INTENT) is None  # the other still announces it: not taken
    # the other chooses again (a new conflict): taken
    assert b._side(OWN, _track(2, 101.0, *OTHER, side=(1, *THEIRS_T, 101.0)), far_ref, OTHER_INTENT).adopted


def test_without_coordination_the_others_side_is_ignored():
    b = _logic(3, coordination=False)
    c = _side(b, (1, *THEIRS_T, 50.0))
    assert c is None or not c.adopted
    assert MpcSettings(variant="sided").coordination is True
    assert MpcSettings(variant="paper").coordination is False
    assert MpcSettings(variant="sided").plan_conflicts is True and MpcSettings(variant="paper").plan_conflicts is False
    assert _logic(3).cfg.plan_conflicts and not _logic(3, plan_conflicts=False).cfg.plan_conflicts


def test_a_side_chosen_before_the_other_was_known_equipped_is_not_announced():
    a = _logic(1)
    a.sides.choices[2] = ps.SideChoice(1, 10.0, np.array([1.0, 0.0]), cooperative=False)
    assert a.passing_sides() == []


def test_a_neighbour_announcing_a_side_is_a_threat_however_far():
    a = _logic(1)
    own = OwnState(150.0, -18520.0 + V * 150.0, 0.0, 0.0, V)
    far = Track(2, 150.0, 0.0, 60_000.0, V, 0.0, None, TrackPlan(150.0, 1.0, _straight(0.0, 60_000.0, V, 0.0)), ())
    assert a.decide(own, [far]).info["threats"] == []
    a2 = _logic(1)
    claimed = Track(2, 150.0, 0.0, 60_000.0, V, 0.0, None, TrackPlan(150.0, 1.0, _straight(0.0, 60_000.0, V, 0.0)),
                    (), side=(1, 0.0, 1.0, 140.0))
    d = a2.decide(own, [claimed])
    assert d.info["threats"] == [2] and a2.sides.choices[2].adopted


def test_a_conflict_already_passed_is_not_started():
    mem = ps.PassingSideMemory(RHO)
    own_ref = _straight(0.0, 0.0, V, 0.0)
    other = _straight(0.0, 500.0, -V, 0.0)  # head-on, closest now, 500 m abeam
    # the relative position is 2 rho past the closest approach along the relative track (+x)
    assert mem.update(0.0, 2, own_ref, other, True, np.array([2 * RHO, -500.0])) is None
    assert 2 not in mem.choices
    assert mem.update(0.0, 2, own_ref, other, True, np.array([0.0, -500.0])) is not None  # not passed: started


def _two_threats(coordination: bool):
    """Own east-bound on its route; intruder 5 head-on, 1.5 km north of the route, 60 s to the closest
    approach, with a kept side asking the own aircraft to pass north of it (4.9 km north in 60 s:
    beyond reach at 2 deg/s); intruder 6 crossing from the north, minutes away."""
    logic = _logic(1, coordination=coordination)
    t = 150.0
    x0 = -18520.0 + V * t
    own = OwnState(t, x0, 0.0, 0.0, V)
    head_on = Track(5, t, x0 + 2 * V * 60.0, 1500.0, -V, 0.0)
    crossing = Track(6, t, x0 + V * 240.0, V * 240.0, 0.0, -V)
    logic.sides.choices[5] = ps.SideChoice(1, t - 10.0, np.array([1.0, 0.0]), False)
    return logic, own, [head_on, crossing]


def test_against_several_threats_a_side_no_plan_can_keep_is_switched():
    # without coordination (the rules before): kept, and missed by kilometres
    logic, own, tracks = _two_threats(coordination=False)
    kept = logic.decide(own, tracks)
    assert set(kept.info["threats"]) == {5, 6}
    assert not kept.info.get("side_switch") and logic.sides.choices[5].orientation == 1
    assert kept.info["max_side_slack_m"] > 1000.0
    logic, own, tracks = _two_threats(coordination=True)
    d = logic.decide(own, tracks)
    assert d.info.get("side_switch") and logic.sides.choices[5].orientation == -1
    assert d.info["max_side_slack_m"] <= 0.5 * kept.info["max_side_slack_m"]
    assert logic.passing_sides() == []  # neither neighbour is equipped: nothing to announce


def test_a_loss_ahead_on_the_plans_that_the_intent_paths_miss_starts_a_conflict_on_them():
    mem = ps.PassingSideMemory(RHO)
    own_ref = _straight(0.0, 0.0, V, 0.0)
    other_intent = _straight(12_000.0, 20_000.0, -V, 0.0)  # on its route: 20 km north, no conflict
    own_plan = _straight(0.0, 0.0, V, 0.0)
    other_plan = _straight(12_000.0, 400.0, -V, 0.0)  # where it will fly: head-on, 400 m abeam
    rel = np.array([-12_000.0, -400.0])
    c = mem.update(0.0, 2, own_ref, other_intent, True, rel, True, plans=(own_plan, other_plan))
    assert c is not None and c.by_plan
    # kept while the plans stay close, though the intent paths are far apart ...
    assert mem.update(1.0, 2, own_ref, other_intent, True, rel, True, plans=(own_plan, other_plan)) is c
    # ... and ended when the plans separate
    away = _straight(12_000.0, 20_000.0, -V, 0.0)
    assert mem.update(2.0, 2, own_ref, other_intent, True, rel, True, plans=(own_plan, away)) is None
    # plans that keep rho and more (a pair avoiding each other) start nothing
    wide = _straight(12_000.0, RHO + 30.0, -V, 0.0)
    assert mem.update(3.0, 2, own_ref, other_intent, True, rel, True, plans=(own_plan, wide)) is None
    assert ps.PLAN_CONFLICT * RHO < RHO
