"""ACAS Xu stand-in logic (agent.acasxu.logic): closed loop, advisory mapping, network choice,
route return, multi-threat rule, and failing fast on a missing network folder.

The networks are read from ``network_dir()`` ($DAA_ACASXU_DIR, else ../shared/acasxu).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from agent.acasxu import ADVISORIES, NetworkBank, acas_inputs, network_dir
from agent.acasxu.logic import (
    CONSIDERATION_RANGE_M,
    DEFAULT_MAX_TURN_RATE,
    AcasXuConfig,
    AcasXuLogic,
    advisory_turn_rate,
    combine_scores,
)
from agent.logic import build_logic as make_logic
from agent.prediction import intent_path
from agent.types import OwnState, Pose, Track
from bus_schemas import messages as msg
from daa.runner import run_inprocess
from world.grid import paper_encounter

COC, WL, WR, SL, SR = (ADVISORIES.index(n) for n in ("COC", "WL", "WR", "SL", "SR"))

pytestmark = pytest.mark.needs_acasxu  # every test here reads the networks

V = 120 * 1852.0 / 3600.0  # 120 kt in m/s
NORTH = math.pi / 2
FAR_ROUTE = [Pose(0.0, 40_000.0, NORTH)]  # a waypoint straight ahead of an aircraft at the origin
TWO_NM = 2 * 1852.0
NMAC_HMD = 500 * 0.3048  # 152.4 m (paper §IV / domain notes)


def own_at(x=0.0, y=0.0, sigma=NORTH, t=0.0) -> OwnState:
    return OwnState(t, x, y, sigma, V)


def intruder(ac_id, x, y, sigma, speed=V, t=0.0) -> Track:
    return Track(ac_id, t, x, y, speed * math.cos(sigma), speed * math.sin(sigma))


@pytest.fixture(scope="module")
def bank() -> NetworkBank:
    return NetworkBank(network_dir())


def scores_of(bank, prev, own: OwnState, tr: Track) -> np.ndarray:
    x = acas_inputs((own.x, own.y), own.sigma, own.speed, (tr.x, tr.y), (tr.vx, tr.vy))
    return bank.get(prev, 0).evaluate(x)


def spy_on(logic: AcasXuLogic) -> list[tuple[int, int]]:
    calls: list[tuple[int, int]] = []
    real = logic.bank.get

    def get(prev_adv, tau_index=0):
        calls.append((prev_adv, tau_index))
        return real(prev_adv, tau_index)

    logic.bank.get = get  # instance attribute shadows the method
    return calls


# --------------------------------------------------------------------------------------------
# 1. Closed loop: head-on, 120 kt, no delay, intruder unequipped
# --------------------------------------------------------------------------------------------


def test_closed_loop_head_on_alerts_before_2nm_and_avoids_nmac():
    sc = paper_encounter(180, 120, "partial", logic="acasxu", delay=0.0)
    log = []

    def on_step(world, decisions):
        a, b = world.ac[1], world.ac[2]
        d = decisions.get(2)
        log.append((world.t, math.hypot(a.x - b.x, a.y - b.y), d.info.get("advisory") if d else None))

    r = run_inprocess(sc, on_step=on_step)
    assert r.delays_s[2] == 0.0
    np.testing.assert_array_equal(r.applied[2], r.issued[2])  # no delay: issued acts at once
    assert all(adv is not None for _, _, adv in log), "AC2 did not run a decision every step"
    alerts = [(t, rng, adv) for t, rng, adv in log if adv != "COC"]
    assert alerts, "the networks never issued a non-COC advisory"
    t_first, rng_first, _ = alerts[0]
    assert rng_first > TWO_NM, f"first alert at range {rng_first:.0f} m, not before 2 NM"
    k = int(round(t_first))
    assert r.issued[2][k] != 0.0  # the alert reached the world as a turn command
    assert np.all(r.issued[1] == 0.0)  # AC1 is unequipped and flies straight
    assert r.metrics.hmd_m > NMAC_HMD
    assert not r.metrics.nmac


# --------------------------------------------------------------------------------------------
# 2. Unit tests
# --------------------------------------------------------------------------------------------


def test_advisory_turn_rates_and_cap():
    cap = math.radians(2.0)
    assert DEFAULT_MAX_TURN_RATE == pytest.approx(cap)
    assert advisory_turn_rate(COC, cap) == 0.0
    assert advisory_turn_rate(WL, cap) == pytest.approx(math.radians(1.5))
    assert advisory_turn_rate(WR, cap) == pytest.approx(-math.radians(1.5))
    assert advisory_turn_rate(SL, cap) == pytest.approx(cap)  # 3 deg/s capped to 2
    assert advisory_turn_rate(SR, cap) == pytest.approx(-cap)
    wide = math.radians(4.0)
    assert advisory_turn_rate(SL, wide) == pytest.approx(math.radians(3.0))
    assert advisory_turn_rate(SR, wide) == pytest.approx(-math.radians(3.0))


def test_strong_left_in_decide_is_capped(bank):
    own = own_at()
    tr = intruder(1, 0.0, 5000.0, -NORTH)  # head-on, 5 km: network 1_1 says strong left
    assert int(np.argmin(scores_of(bank, COC, own, tr))) == SL
    d = AcasXuLogic(2, V, FAR_ROUTE, AcasXuConfig()).decide(own, [tr])
    assert d.info["advisory"] == "SL" and d.info["status"] == "acasxu:SL"
    assert d.turn_rate == pytest.approx(math.radians(2.0))
    assert d.plan_u is None and d.plan_states is None
    assert d.info["solve_time_s"] >= 0.0
    d4 = AcasXuLogic(2, V, FAR_ROUTE, AcasXuConfig(max_turn_rate=math.radians(4.0))).decide(own, [tr])
    assert d4.turn_rate == pytest.approx(math.radians(3.0))


def test_previous_advisory_selects_the_network(bank):
    logic = AcasXuLogic(2, V, FAR_ROUTE, AcasXuConfig())
    calls = spy_on(logic)
    own = own_at()
    tr = intruder(1, 0.0, 6000.0, -NORTH)  # head-on, 6 km: network 1_1 says weak left
    d1 = logic.decide(own, [tr])
    assert calls == [(COC, 0)]
    assert d1.info["advisory"] == "WL"
    assert d1.info["network"] == "ACASXU_run2a_1_1_batch_2000.nnet"
    own2 = own_at(t=1.0, y=V)
    tr2 = intruder(1, 0.0, 6000.0 - V, -NORTH, t=1.0)
    d2 = logic.decide(own2, [tr2])
    assert calls[-1] == (WL, 0)
    assert d2.info["network"] == "ACASXU_run2a_2_1_batch_2000.nnet"
    assert d2.info["scores"] == pytest.approx(scores_of(bank, WL, own2, tr2).tolist())
    assert d2.info["advisory"] == ADVISORIES[int(np.argmin(scores_of(bank, WL, own2, tr2)))]


def test_tau_index_selects_the_network_column():
    logic = AcasXuLogic(2, V, FAR_ROUTE, AcasXuConfig(tau_index=3))
    calls = spy_on(logic)
    d = logic.decide(own_at(), [intruder(1, 0.0, 6000.0, -NORTH)])
    assert calls == [(COC, 3)]
    assert d.info["network"] == "ACASXU_run2a_1_4_batch_2000.nnet"


@pytest.mark.parametrize("x0, sign", [(2000.0, +1), (-2000.0, -1)])
def test_clear_of_conflict_steers_back_to_route(x0, sign):
    wp = Pose(0.0, 20_000.0, NORTH)
    logic = AcasXuLogic(2, V, [wp], AcasXuConfig())
    own = own_at(x=x0)  # 2 km east (west) of the route, heading north: turn left (right) back
    d = logic.decide(own, [])
    assert d.info["advisory"] == "COC"
    assert sign * d.turn_rate > 0.0
    _, u = intent_path(own.pose, wp, V, logic.cfg.max_turn_rate, 1)
    assert d.turn_rate == pytest.approx(float(u[0]))
    assert abs(d.turn_rate) <= logic.cfg.max_turn_rate + 1e-12
    # A harmless intruder (behind, flying away) changes nothing: still COC and back to the route.
    d2 = AcasXuLogic(2, V, [wp], AcasXuConfig()).decide(own, [intruder(1, x0, -8000.0, -NORTH)])
    assert d2.info["advisory"] == "COC"
    assert d2.turn_rate == pytest.approx(d.turn_rate)


def test_two_intruders_sum_rule(bank):
    own = own_at()
    a = intruder(1, 0.0, 5000.0, -NORTH)  # head-on, alone: strong left
    b = intruder(3, -4000.0, 2000.0, 0.0)  # from the left, crossing: alone weak right
    sa, sb = scores_of(bank, COC, own, a), scores_of(bank, COC, own, b)
    assert int(np.argmin(sa)) == SL and int(np.argmin(sb)) == WR
    expected = int(np.argmin(sa + sb))
    d = AcasXuLogic(2, V, FAR_ROUTE, AcasXuConfig(multi_threat="sum")).decide(own, [a, b])
    assert d.info["advisory"] == ADVISORIES[expected]
    assert d.info["scores"] == pytest.approx((sa + sb).tolist())
    # With these networks the fused cost is lowest at COC: the opposite turns cancel out.
    assert expected == COC
    assert d.info["advisory"] != AcasXuLogic(2, V, FAR_ROUTE, AcasXuConfig()).decide(own, [a]).info["advisory"]


def test_two_intruders_worst_rule(bank):
    own = own_at()
    a = intruder(1, 0.0, 5000.0, -NORTH)
    b = intruder(3, -4000.0, 2000.0, 0.0)
    sa, sb = scores_of(bank, COC, own, a), scores_of(bank, COC, own, b)
    margin = lambda s: s[COC] - np.delete(s, COC).min()  # noqa: E731
    assert margin(sa) > margin(sb)  # a is the most threatening one
    for order in ([a, b], [b, a]):
        d = AcasXuLogic(2, V, FAR_ROUTE, AcasXuConfig(multi_threat="worst")).decide(own, order)
        assert d.info["advisory"] == "SL"
        assert d.turn_rate == pytest.approx(math.radians(2.0))
    adv, comb = combine_scores(np.stack([sb, sa]), "worst")
    assert adv == SL and comb == pytest.approx(sa)


def test_intruders_beyond_consideration_range_are_ignored():
    logic = AcasXuLogic(2, V, FAR_ROUTE, AcasXuConfig())
    calls = spy_on(logic)
    assert CONSIDERATION_RANGE_M == pytest.approx(60760 * 0.3048)  # README: largest range input
    far = intruder(1, 0.0, 18_600.0, -NORTH)
    d = logic.decide(own_at(), [far])
    assert calls == [] and d.info["threats"] == [] and d.info["advisory"] == "COC"
    near = intruder(1, 0.0, 18_400.0, -NORTH)
    d = logic.decide(own_at(t=1.0), [near])
    assert calls == [(COC, 0)] and d.info["threats"] == [1]


def test_config_validation():
    with pytest.raises(ValueError, match="multi_threat"):
        AcasXuConfig(multi_threat="max")
    with pytest.raises(ValueError, match="tau_index"):
        AcasXuConfig(tau_index=9)
    with pytest.raises(ValueError, match="max_turn_rate"):
        AcasXuConfig(max_turn_rate=0.0)


def _agent_config(params: dict, max_turn_rate=math.radians(2.0)) -> msg.AgentConfig:
    return msg.AgentConfig(
        run="t", ac_id=2, speed=V, z=2438.4, initial=msg.Waypoint(0.0, 0.0, NORTH),
        route=[msg.Waypoint(0.0, 40_000.0, NORTH)], equipped=True, logic="acasxu", policy="common",
        nominal_delay_s=1.0, max_turn_rate=max_turn_rate, settings=params,
    )


def test_make_logic_builds_acasxu_from_agent_config():
    logic = make_logic(_agent_config({}, max_turn_rate=math.radians(1.0)))
    assert isinstance(logic, AcasXuLogic)
    assert logic.cfg.max_turn_rate == pytest.approx(math.radians(1.0))
    assert logic.queue == [] and logic.route.waypoint == Pose(0.0, 40_000.0, NORTH)
    d = logic.decide(own_at(), [intruder(1, 0.0, 5000.0, -NORTH)])
    assert d.info["advisory"] == "SL" and d.turn_rate == pytest.approx(math.radians(1.0))


# --------------------------------------------------------------------------------------------
# 3. A missing network folder fails at construction, naming the folder
# --------------------------------------------------------------------------------------------


def test_missing_network_folder_fails_at_construction(tmp_path):
    missing = tmp_path / "no_such_acasxu_folder"
    with pytest.raises(FileNotFoundError, match="no_such_acasxu_folder"):
        AcasXuLogic(2, V, FAR_ROUTE, AcasXuConfig(network_dir=str(missing)))
    with pytest.raises(FileNotFoundError, match="no_such_acasxu_folder"):
        make_logic(_agent_config({"network_dir": str(missing)}))


def test_empty_network_folder_fails_at_construction(tmp_path):
    empty = tmp_path / "empty_acasxu"
    empty.mkdir()
    with pytest.raises(FileNotFoundError, match="empty_acasxu") as exc:
        AcasXuLogic(2, V, FAR_ROUTE, AcasXuConfig(network_dir=str(empty)))
    assert "45" in str(exc.value)


# --- coordination (module docstring, step 5) and the return to the route (step 6) ------------------
def test_complementary_senses_by_hand():
    from agent.acasxu.logic import complementary_sense

    # head-on, A east-bound at the origin, B west-bound 6 km east: the miss vector has no direction,
    # and either way both turn left or both right (perp(v_B).n and perp(v_A).n have opposite signs)
    a, va, b, vb = (0.0, 0.0), (V, 0.0), (6000.0, 0.0), (-V, 0.0)
    for s in (+1, -1):
        assert complementary_sense(a, va, b, vb, s) == s and complementary_sense(b, vb, a, va, s) == s
    # 90 deg crossing: A north-bound at the origin, B west-bound at (6000, 6500): at the closest approach
    # B is at m = (-250, 250) from A (north-west); B turning left (south) moves m toward (+1, -1), to
    # pass behind A, and so does A turning left (west): complementary = left for left
    a, va, b, vb = (0.0, 0.0), (0.0, 60.0), (6000.0, 6500.0), (-60.0, 0.0)
    assert complementary_sense(a, va, b, vb, +1) == +1 and complementary_sense(a, va, b, vb, -1) == -1
    assert complementary_sense(a, va, b, vb, 0) == 0


def test_both_aircraft_reach_complementary_senses_from_the_same_data():
    from agent.acasxu.logic import complementary_sense

    rng = np.random.default_rng(7)
    for _ in range(200):
        a, b = rng.uniform(-8000, 8000, 2), rng.uniform(-8000, 8000, 2)
        va, vb = rng.uniform(-70, 70, 2), rng.uniform(-70, 70, 2)
        for s in (+1, -1):
            sb = complementary_sense(a, va, b, vb, s)  # B's answer to A's sense s ...
            if sb:  # ... and A's answer to that is s again: one pair of senses, whoever answers
                assert complementary_sense(b, vb, a, va, sb) == s


def _head_on_pair():
    own = own_at()
    return own, lambda sense, since: Track(1, 0.0, 0.0, 5000.0, 0.0, -V, sense=sense, sense_since=since)


COORDINATED = AcasXuConfig(coordination=True, resume="clear")  # the preset acasxu-coordinated


def test_a_neighbour_that_took_a_sense_first_is_complemented(bank):
    own, peer = _head_on_pair()
    free = AcasXuLogic(2, V, FAR_ROUTE, COORDINATED)
    mine = free.decide(own, [peer(0, 0.0)])  # no sense announced: the network's own choice
    assert mine.info["advisory"] != "COC" and "coordinated_with" not in mine.info
    theirs = -int(np.sign(mine.turn_rate))  # the neighbour (lower id) announced the other sense, earlier
    logic = AcasXuLogic(2, V, FAR_ROUTE, COORDINATED)
    d = logic.decide(own, [peer(theirs, 0.0)])
    assert np.sign(d.turn_rate) == theirs and d.info["coordinated_with"] == 1  # head-on: the same sense
    assert logic.sense == theirs and logic.sense_since == own.t
    # a neighbour that took its sense after this aircraft does not move it
    later = AcasXuLogic(2, V, FAR_ROUTE, COORDINATED)
    later.decide(own, [peer(0, 0.0)])
    d = later.decide(own_at(t=1.0), [peer(theirs, 1.0)])
    assert np.sign(d.turn_rate) == -theirs and "coordinated_with" not in d.info


def test_without_coordination_or_intent_the_choice_is_the_network_s(bank):
    own, peer = _head_on_pair()
    free = AcasXuLogic(2, V, FAR_ROUTE, COORDINATED).decide(own, [peer(0, 0.0)])
    off = AcasXuLogic(2, V, FAR_ROUTE, AcasXuConfig())  # the default: uncoordinated
    assert off.reads_intents is False
    d = off.decide(own, [peer(-int(np.sign(free.turn_rate)), 0.0)])
    assert d.turn_rate == free.turn_rate


def test_coordination_ends_the_head_on_turn_into_each_other():
    """The 180 deg, 120 kt, slow-delay encounter with both aircraft equipped: uncoordinated, both
    turned west and flew 54.7 km of extra distance (losing well clear); coordinated, they do not."""
    out = {}
    for coordination, resume in ((False, "direct"), (True, "clear")):
        sc = paper_encounter(180, 120, "all", logic="acasxu", policy="common", delay="slow",
                             logic_settings={"coordination": coordination, "resume": resume})
        out[coordination] = run_inprocess(sc).metrics
    assert out[False].afd_m > 20_000.0
    assert not out[True].ldwc and not out[True].nmac and out[True].afd_m < 0.1 * out[False].afd_m


def test_the_way_back_is_taken_only_when_clear(bank):
    """After clear of conflict with resume = clear the aircraft holds its track while the COC network
    would alert along the way back; with nothing near it turns back at once."""
    logic = AcasXuLogic(2, V, FAR_ROUTE, COORDINATED)
    logic.holding = True  # as after an alert
    # 2 km west of its route, heading north; an intruder set to meet it head-on on its way back, 60 s on
    own = own_at(x=-2000.0)
    states, u = intent_path(own.pose, FAR_ROUTE[0], V, logic.cfg.max_turn_rate, 60)
    h = states[60, 2]
    meet = Track(1, 0.0, states[60, 0] + 60 * V * math.cos(h), states[60, 1] + 60 * V * math.sin(h),
                 -V * math.cos(h), -V * math.sin(h))
    assert logic._way_back_clear(own, FAR_ROUTE[0], [meet]) is False
    far = Track(1, 0.0, 0.0, -15_000.0, 0.0, -V)  # behind, flying away
    assert logic._way_back_clear(own, FAR_ROUTE[0], [far]) is True
    d = logic.decide(own, [far])
    assert d.info["advisory"] == "COC" and d.turn_rate == pytest.approx(float(u[0])) and logic.holding is False
    logic.holding = True
    d = logic.decide(own_at(x=-2000.0, t=1.0), [meet])
    assert d.info["advisory"] in ("COC-hold", "WL", "WR", "SL", "SR")
    if d.info["advisory"] == "COC-hold":
        assert d.turn_rate == 0.0 and logic.holding
