"""Commands a real aircraft can follow (issue 12): no full reversals of the issued turn rate.

Two mechanisms (agent/core.py): the default MPC changes its turn rate by at most
SIDED_TURN_ACCEL_DEG per second, and a neighbour's plan is predicted by the mean of its last two
plans, which damps the period-2 cycle two equipped aircraft fell into (in the 180 deg / 120 kt
quick encounter: 51 full reversals per aircraft before, benchmarks/results/reversals.json).
"""
import math

import numpy as np
import pytest

from agent.core import PLAN_MAX_AGE_S, PLAN_MEAN_MAX_GAP_S, AgentCore
from agent.types import Pose
from bus_schemas.logic_settings import SIDED_TURN_ACCEL_DEG
from bus_schemas import messages as msg
from daa.runner import run_inprocess
from world.grid import AC2_SPEEDS_KT, RELATIVE_TRACKS_DEG, paper_encounter
from world.metrics import direction_changes, full_reversals

pytestmark = pytest.mark.slow  # the quick tier (-m "not slow") leaves these out: docs/contributing.md

DEG = math.pi / 180.0


@pytest.fixture(scope="module")
def quick_all():
    """The 8 all-equipped encounters at the quick delay (4 s), with the default MPC."""
    return {(h, v): run_inprocess(paper_encounter(h, v, "all", delay="quick"))
            for h in RELATIVE_TRACKS_DEG for v in AC2_SPEEDS_KT}


def test_no_full_reversal_and_the_change_limit_holds_end_to_end(quick_all):
    for key, res in quick_all.items():
        assert not res.metrics.ldwc and not res.metrics.nmac, key
        for ac, u in res.issued.items():
            assert full_reversals(u) <= 1, (key, ac)
            # what the world applied changes by at most the limit per 1 s step
            assert np.max(np.abs(np.diff(u))) <= SIDED_TURN_ACCEL_DEG * DEG * (1 + 1e-9), (key, ac)


def test_the_head_on_cycle_is_gone(quick_all):
    """180/120: a period-2 cycle of full reversals (51 per aircraft) before; not even a wobble now."""
    for ac, u in quick_all[(180.0, 120.0)].issued.items():
        assert direction_changes(u) == 0, ac


def _intent(t: float, xy_at) -> msg.Intent:
    plan = msg.Plan(t, 1.0, [xy_at(t + k) for k in range(5)])
    return msg.Intent("r", 2, t, 61.7, [msg.Waypoint(0.0, 0.0, 0.0)], 0, plan, [])


def _core() -> AgentCore:
    cfg = msg.AgentConfig(run="r", ac_id=1, speed=61.7, z=2438.4, initial=msg.Waypoint(0.0, 0.0, 0.0),
                          route=[msg.Waypoint(1e4, 0.0, 0.0)], equipped=True, logic="mpc", policy="predict",
                          nominal_delay_s=1.0, max_turn_rate=2 * DEG, settings={"variant": "sided"})
    return AgentCore(cfg)


def test_a_neighbours_plan_is_the_mean_of_its_last_two():
    core = _core()
    core.on_intent(_intent(10.0, lambda t: (100.0 * t, 0.0)))
    core.on_intent(_intent(11.0, lambda t: (100.0 * t, 40.0)))
    core.on_intent(_intent(12.0, lambda t: (100.0 * t, 999.0)))  # published during tick 12: not used
    obs = [msg.Observation("r", 1, 2, 12.0, 1200.0, 20.0, 2438.4, 100.0, 0.0)]
    (tr,) = core.tracks(12.0, obs)
    assert tr.plan.t0 == 11.0
    np.testing.assert_allclose(tr.plan.xy[:, 1], 20.0)  # (0 + 40) / 2 at the newest plan's times
    np.testing.assert_allclose(tr.plan.xy[:, 0], 100.0 * (11.0 + np.arange(5)))


def test_a_stale_older_plan_is_not_averaged_in():
    core = _core()
    core.on_intent(_intent(10.0, lambda t: (100.0 * t, 0.0)))
    core.on_intent(_intent(10.0 + PLAN_MEAN_MAX_GAP_S + 1.0, lambda t: (100.0 * t, 40.0)))
    t = 10.0 + PLAN_MEAN_MAX_GAP_S + 2.0
    obs = [msg.Observation("r", 1, 2, t, 0.0, 0.0, 2438.4, 100.0, 0.0)]
    (tr,) = core.tracks(t, obs)
    np.testing.assert_allclose(tr.plan.xy[:, 1], 40.0)


def test_a_neighbour_whose_intents_stop_is_no_longer_flown_by_its_plan():
    core = _core()
    it = _intent(10.0, lambda t: (100.0 * t, 0.0))
    core.on_intent(msg.Intent(it.run, it.ac_id, it.t, it.speed, it.route, it.next_wp, it.plan, [0.01, 0.02]))
    obs = lambda t: [msg.Observation("r", 1, 2, t, 100.0 * t, 0.0, 2438.4, 100.0, 0.0)]  # noqa: E731
    (fresh,) = core.tracks(10.0 + PLAN_MAX_AGE_S, obs(10.0 + PLAN_MAX_AGE_S))
    assert fresh.plan is not None and fresh.queued_turn_rates == (0.01, 0.02)
    (stale,) = core.tracks(10.5 + PLAN_MAX_AGE_S, obs(10.5 + PLAN_MAX_AGE_S))
    assert stale.plan is None and stale.queued_turn_rates == ()  # its last plan and commands are past
    assert stale.waypoint == Pose(0.0, 0.0, 0.0)  # its route still says where it is heading


def test_a_plans_points_are_a_read_only_array_and_a_decoded_plans_are_not_copied():
    """AgentCore keeps the last three intents of a neighbour and reads their plans' points as a
    read-only array: a decoded plan's as they are (wire format 4), a list of points converted."""
    from bus_schemas import codec

    core = _core()
    for k in range(20):
        core.on_intent(_intent(10.0 + k, lambda t, k=k: (100.0 * t, float(k))))
        obs = [msg.Observation("r", 1, 2, 11.0 + k, 100.0 * (11 + k), float(k), 2438.4, 100.0, 0.0)]
        (tr,) = core.tracks(11.0 + k, obs)
        assert tr.plan.t0 == 10.0 + k and np.allclose(tr.plan.xy[:, 1], k - 0.5 if k else 0.0)
        assert len(core._intents[2]) <= 3
    listed = core._intents[2][-1].plan
    xy = core._xy(listed)
    assert type(listed.xy) is list and not xy.flags.writeable and xy.tolist() == [list(p) for p in listed.xy]
    wire = bytes(bytearray(codec.encode(core._intents[2][-1])))  # as from another process
    decoded = codec.decode(wire, msg.Intent).plan
    assert core._xy(decoded) is decoded.xy and not decoded.xy.flags.writeable
