"""The delay the own flight shows (agent/dead_time.py) and the MPC that plans with it."""
import math
from collections import deque

import numpy as np
import pytest

from agent.dead_time import DeadTimeEstimator
from agent.mpc_logic import MpcLogic, logic_config
from agent.types import OwnState, Pose
from bus_schemas.logic_settings import MpcSettings
from bus_schemas.vocabulary import MAX_TURN_RATE_RAD

U = math.radians(1.5)  # rad/s, a command inside the 2 deg/s limit


def _fly(est: DeadTimeEstimator, delay: int, commands: list[float | None], response=None) -> list[int]:
    """A unicycle behind a delay line of ``delay`` steps (starting wings level), commanded each step
    (None: no command that step, the line flies 0); the estimate before each decision."""
    line = deque([0.0] * delay)
    heading, out = 0.3, []
    for k, c in enumerate(commands):
        est.observe(float(k), heading)
        out.append(est.estimate())
        if c is not None:
            est.issued(float(k), c)
        line.append(0.0 if c is None else c)
        flown = line.popleft()
        heading += (flown if response is None else response(flown)) * 1.0
    return out


def test_with_nothing_commanded_every_delay_is_possible_and_the_nominal_one_is_kept():
    est = DeadTimeEstimator(4, 1.0)
    assert _fly(est, 9, [0.0] * 30) == [4] * 30
    assert est.consistent and est.standing.all()


def test_a_longer_delay_than_assumed_is_seen_growing_and_then_exactly():
    est = DeadTimeEstimator(4, 1.0)
    cmds = [0.0] * 10 + [U] * 40
    seen = _fly(est, 12, cmds)
    assert seen[:15] == [4] * 15  # the turn commanded at step 10 could have acted at 14 at the earliest
    for k in range(15, 23):  # not yet flown at step k - 1: the delay is at least its age
        assert seen[k] == k - 10
    assert seen[23:] == [12] * (len(cmds) - 23)  # the heading moved at step 22 -> 23: 12 steps exactly
    assert est.consistent and est.estimate() == 12


def test_a_shorter_delay_than_assumed_is_found_when_the_turn_shows():
    est = DeadTimeEstimator(4, 1.0)
    seen = _fly(est, 1, [0.0] * 5 + [U, -U, U, 0.0] + [0.0] * 10)
    assert seen[:7] == [4] * 7 and seen[7:] == [1] * (len(seen) - 7)


def test_a_tie_takes_the_longer_delay():
    # a constant command from the first step: delays of 3 and 5 fly the same until step 4
    est = DeadTimeEstimator(4, 1.0)
    for k in range(4):
        est.observe(float(k), 0.0)
        est.issued(float(k), U)
    est.standing[4] = False
    assert est.estimate() == 5


def test_a_missed_command_rules_nothing_out():
    est = DeadTimeEstimator(2, 1.0)
    seen = _fly(est, 3, [0.0, 0.0, U, None, U, U, U, 0.0, 0.0, 0.0])
    assert est.consistent and seen[-1] == 3


def test_a_response_that_is_no_dead_time_leaves_the_nominal_delay_and_says_so():
    est = DeadTimeEstimator(4, 1.0)
    seen = _fly(est, 2, [0.0] * 5 + [U] * 20, response=lambda u: 0.7 * u)  # an autopilot flying 70 %
    assert not est.consistent and seen[-1] == 4


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="nominal_steps"):
        DeadTimeEstimator(-1, 1.0)
    with pytest.raises(ValueError, match="command must be finite"):
        DeadTimeEstimator(1, 1.0).issued(0.0, float("nan"))
    with pytest.raises(ValueError, match="delay_estimate"):
        MpcSettings(delay_estimate="guess")


def _logic(estimate: str, nominal_s: float) -> MpcLogic:
    route = [Pose(0.0, 40_000.0, math.pi / 2)]
    cfg = logic_config(MpcSettings(delay_estimate=estimate), MAX_TURN_RATE_RAD, "predict", nominal_s)
    return MpcLogic(2, 61.7, route, cfg, Pose(0.0, 0.0, math.pi / 2))


def test_the_mpc_plans_with_the_delay_it_sees_and_publishes_the_commands_on_their_way():
    # a route that turns at once (east, from a northbound start); the world flies each command 9 steps
    # late, where the aircraft was told 4
    route = [Pose(30_000.0, 10_000.0, 0.0)]
    cfg = logic_config(MpcSettings(), MAX_TURN_RATE_RAD, "predict", 4.0)
    logic = MpcLogic(2, 61.7, route, cfg, Pose(0.0, 0.0, math.pi / 2))
    assert logic.delay_steps == 4 and len(logic.queue) == 4
    line, issued, seen = deque([0.0] * 9), [], []
    x, y, sigma = 0.0, 0.0, math.pi / 2
    for k in range(30):
        d = logic.decide(OwnState(t=float(k), x=x, y=y, sigma=sigma, speed=61.7), [])
        seen.append(logic.delay_steps)
        issued.append(d.turn_rate)
        line.append(d.turn_rate)
        sigma += line.popleft()
        x, y = x + 61.7 * math.cos(sigma), y + 61.7 * math.sin(sigma)
    first = next(k for k, u in enumerate(issued) if abs(u) > 1e-9)
    assert seen[first + 10:] == [9] * (30 - first - 10)  # seen once the first turn acted
    assert d.info["delay_steps"] == 9 and d.info["delay_consistent"]
    assert list(logic.queue) == pytest.approx(issued[-10:-1])  # the 9 issued before this one are on their way
    assert np.allclose(d.plan_u[:9], issued[-10:-1])  # and the plan flies them first


def test_a_delay_far_longer_than_the_mean_no_longer_weaves_the_aircraft_about_its_route():
    # 135 deg / 140 kt, lognormal delays, both equipped, seed 0: AC1 drew 23.7 s against the 4 s mean
    # it is told. Planned from a state 20 s stale it weaved +-2 km about its route for the whole run
    # (6178 m of additional distance, 21x the full-information bound; docs/results/table-near-optimal).
    from daa.runner import run_inprocess
    from world.grid import paper_encounter

    afd = {}
    for estimate in ("nominal", "observed"):
        sc = paper_encounter(135.0, 140.0, "all", delay="stoch", seed=0, logic_settings={"delay_estimate": estimate})
        res = run_inprocess(sc).summary()
        assert res["delays_s"]["1"] == pytest.approx(23.68, abs=0.01) and not res["ldwc"]
        afd[estimate] = res["afd_by_aircraft"]["1"]
    assert afd["nominal"] > 3000.0 and afd["observed"] < 500.0


def test_the_nominal_delay_is_kept_when_asked_and_by_the_paper_variant():
    assert _logic("nominal", 4.0).dead_time is None
    assert MpcSettings(variant="paper").delay_estimate == "nominal"
    assert MpcSettings().delay_estimate == "observed"
