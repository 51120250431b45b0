"""The MPC's model of its autopilot's turn-rate lag (issue 29): a default per dynamics, told by the
world (a frame origin means an autopilot), and what it changes in the plan: the commands on their
way, one step more."""
from __future__ import annotations

import math

import numpy as np
import pytest

from agent.logic import LogicSetup
from agent.mpc_logic import MpcLogic, logic_config
from agent.types import OwnState, Pose
from bus_schemas.logic_settings import AUTOPILOT_RESPONSE_LAG_S, MpcSettings
from world.engine import World
from world.grid import paper_encounter


def test_the_lag_defaults_by_dynamics_and_a_setting_overrides_it():
    s = MpcSettings()
    assert logic_config(s, math.radians(2), "predict", 1.0, on_autopilot=False).response_lag_s == 0.0
    assert logic_config(s, math.radians(2), "predict", 1.0, on_autopilot=True).response_lag_s == AUTOPILOT_RESPONSE_LAG_S
    assert logic_config(MpcSettings(response_lag_s=0.0), math.radians(2), "predict", 1.0, True).response_lag_s == 0.0
    assert logic_config(MpcSettings(response_lag_s=2.0), math.radians(2), "predict", 1.0, False).response_lag_s == 2.0
    with pytest.raises(ValueError):
        MpcSettings(response_lag_s=-1.0)


def test_the_world_tells_an_autopilot_flown_aircraft_so():
    sc = paper_encounter(90.0, 120.0, "partial", dynamics="sitl")
    w = World(sc, "t", external={2: object()})
    assert LogicSetup.of(w.agent_config(2)).on_autopilot
    assert not LogicSetup.of(w.agent_config(1)).on_autopilot
    assert not LogicSetup.of(World(paper_encounter(90.0, 120.0, "partial"), "t").agent_config(2)).on_autopilot


def test_the_lag_adds_one_command_on_its_way_and_issues_one_step_further_ahead():
    route = [Pose(0.0, 20_000.0, math.pi / 2)]
    start = Pose(0.0, 0.0, math.pi / 2)
    cfg = lambda lag: logic_config(MpcSettings(response_lag_s=lag), math.radians(2), "predict", 1.0)  # noqa: E731
    plain, lagged = (MpcLogic(2, 61.7, route, cfg(lag), start) for lag in (0.0, 1.0))
    assert plain.delay_steps == 1 and lagged.delay_steps == 2
    own = OwnState(t=0.0, x=0.0, y=0.0, sigma=math.pi / 2, speed=61.7)
    for logic in (plain, lagged):
        logic.queue = type(logic.queue)([0.01] * logic.delay_steps)  # commands already on their way
        d = logic.decide(own, [])
        k = logic.delay_steps
        assert np.allclose(d.plan_u[:k], 0.01)  # the plan flies them first (fixed leading controls)
        assert d.turn_rate == pytest.approx(float(np.clip(d.plan_u[k], -math.radians(2), math.radians(2))))
    assert len(lagged.queue) == 2 and len(plain.queue) == 1
