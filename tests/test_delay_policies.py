"""The delay policies of paper §III-B, checked on the commands the world actually applied."""
import numpy as np
import pytest

from daa.runner import run_inprocess
from world.grid import paper_encounter

pytestmark = pytest.mark.slow  # the quick tier (-m "not slow") leaves these out: docs/contributing.md

DELAY_S = 4  # the paper's "quick" delay: 4 whole steps


def _run(policy, variant="paper"):
    sc = paper_encounter(90, 120, "partial", delay=float(DELAY_S), policy=policy, logic_settings={"variant": variant},
                         t_cpa=140.0, duration=170.0)
    plans = {}

    def hook(world, decisions):
        d = decisions[2]
        plans[int(round(world.t))] = (d.plan_u.copy() if d.plan_u is not None else None)

    res = run_inprocess(sc, on_step=hook)
    return res, plans


@pytest.fixture(scope="module")
def delay_run():
    return _run("delay")


def test_pi_delay_applies_element_delta_of_the_plan_made_delta_ago(delay_run):
    res, plans = delay_run
    applied = res.applied[2]
    checked = nonzero = 0
    for k in range(DELAY_S, len(applied)):
        plan = plans[k - DELAY_S]
        assert applied[k] == pytest.approx(plan[DELAY_S], abs=1e-8), f"t={k}"
        checked += 1
        nonzero += abs(plan[DELAY_S]) > 1e-4
    assert checked > 100 and nonzero > 10  # the conflict produced real manoeuvres to check


def test_pi_delay_is_not_pi_common(delay_run):
    # element delta differs from element 0 somewhere in the manoeuvre, so the test above is not vacuous
    _, plans = delay_run
    diffs = [abs(p[DELAY_S] - p[0]) for p in plans.values() if p is not None]
    assert max(diffs) > 1e-3


def test_pi_common_applies_first_element_of_the_plan_made_delta_ago():
    res, plans = _run("common")
    applied = res.applied[2]
    for k in range(DELAY_S, len(applied)):
        assert applied[k] == pytest.approx(plans[k - DELAY_S][0], abs=1e-8)


def test_pi_predict_plans_through_the_commands_already_on_their_way():
    res, plans = _run("predict", variant="sided")
    issued = res.issued[2]
    moved = 0
    for k in range(DELAY_S, len(issued)):
        plan = plans[k]
        # u_0..u_{delta-1} of the plan made at t=k are the commands issued at k-delta..k-1
        np.testing.assert_allclose(plan[:DELAY_S], issued[k - DELAY_S:k], atol=1e-9)
        assert issued[k] == pytest.approx(plan[DELAY_S], abs=1e-8)
        moved += abs(issued[k]) > 1e-4
    assert moved > 10
