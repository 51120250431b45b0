"""Aircraft on external dynamics inside a run: the scenario fields, the world's plumbing, and the
90 deg / 120 kt partial encounter with AC2 flown on daa-sitl through the MAVLink adapter."""
from __future__ import annotations

import math

import numpy as np

import pytest

from daa.runner import run_inprocess
from world.engine import World
from world.grid import paper_encounter
from world.scenario import ScenarioError, dump_toml, load_scenario, scenario_from_dict, to_toml_dict

pytestmark = pytest.mark.slow  # the quick tier (-m "not slow") leaves these out: docs/contributing.md

RHO_M = 3334.0  # DO-365 horizontal threshold (domain-notes)


def test_sitl_aircraft_need_an_origin_and_the_fields_round_trip(tmp_path):
    sc = paper_encounter(90, 120, "partial", dynamics="sitl")
    d = to_toml_dict(sc)
    assert d["origin"]["lat_deg"] == 47.0 and [a.get("dynamics") for a in d["aircraft"]] == [None, "sitl"]
    f = tmp_path / "s.toml"
    f.write_text(dump_toml(sc))
    assert load_scenario(f) == sc
    d.pop("origin")
    with pytest.raises(ScenarioError, match=r"\[origin\]"):
        scenario_from_dict(d)
    assert "origin" not in to_toml_dict(paper_encounter(90, 120))  # kinematic scenarios unchanged
    with pytest.raises(ValueError, match="dynamics"):
        paper_encounter(90, 120, dynamics="x-plane")


class Unicycle:
    """An external simulator that flies the world's own unicycle: the plumbing must not change a run."""

    def __init__(self, spec):
        self.x, self.y, self.z, self.sigma, self.v = spec.x_m, spec.y_m, spec.z, spec.sigma, spec.speed

    def advance(self, u, dt):
        self.x += dt * self.v * math.cos(self.sigma)
        self.y += dt * self.v * math.sin(self.sigma)
        self.sigma += dt * u
        return self.x, self.y, self.z, self.sigma, self.v


def test_external_dynamics_plumbing_reproduces_the_unicycle():
    from bus_schemas.bus import InMemoryBus
    from agent.node import AgentNode
    from world.node import WorldNode

    ref = run_inprocess(paper_encounter(90, 120, "partial", duration=200.0, t_cpa=150.0)).summary()
    # the MPC models an autopilot's lag on external dynamics (response_lag_s); a unicycle behind the
    # plumbing has none, so the same logic as the reference is told so
    sc = paper_encounter(90, 120, "partial", duration=200.0, t_cpa=150.0, dynamics="sitl",
                         logic_settings={"response_lag_s": 0.0})
    world = World(sc, "x", {2: Unicycle(sc.aircraft[1])})
    bus = InMemoryBus()
    wn = WorldNode(bus, world)
    agents = [AgentNode(bus, "x", i) for i in (1, 2)]
    wn.send_configs()
    while not world.done:
        wn.tick()
        wn.advance()
    got = world.result().summary()
    for k in ("hmd_m", "afd_m", "ldwc", "nmac"):
        assert got[k] == pytest.approx(ref[k], rel=1e-9, abs=1e-6), k
    assert got["turn_rate_tracking"]["2"]["max_deg_s"] < 1e-6
    for a in agents:
        a.close()


def test_missing_or_broken_simulators_are_refused():
    sc = paper_encounter(90, 120, "partial", dynamics="sitl")
    with pytest.raises(ValueError, match="external dynamics"):
        World(sc, "x")

    class Broken(Unicycle):
        def advance(self, u, dt):
            return math.nan, 0.0, 0.0, 0.0, 1.0

    w = World(sc, "x", {2: Broken(sc.aircraft[1])})
    with pytest.raises(RuntimeError, match="non-finite"):
        w.step({})


def test_paper_encounter_flown_on_daa_sitl_keeps_well_clear():
    res = run_inprocess(paper_encounter(90, 120, "partial", dynamics="sitl"))
    s = res.summary()
    assert s["status"] == "ok" and not s["ldwc"] and not s["nmac"]
    assert s["hmd_m"] >= RHO_M
    track = s["turn_rate_tracking"]["2"]
    assert track["rms_deg_s"] < 1.0  # the DHC-6's roll dynamics lag the commands, within a deg/s RMS
    assert 0.0 < s["afd_by_aircraft"]["2"] < 5000.0 and abs(s["afd_by_aircraft"]["1"]) < 1.0


def test_an_aircraft_whose_commands_stop_flies_its_last_plan_then_wings_level():
    """The world's policy for a missing command (World.fallback_command): not the last turn rate."""
    from bus_schemas.bus import InMemoryBus
    from agent.node import AgentNode
    from world.node import WorldNode

    sc = paper_encounter(90, 120, "partial", delay="quick", duration=400.0)
    world = World(sc, "x")
    bus = InMemoryBus()
    wn = WorldNode(bus, world)
    agents = [AgentNode(bus, "x", i) for i in (1, 2)]
    wn.send_configs()
    t_stop = 95.0  # AC2 is turning then (it starts near t = 88 s)
    while not world.done:
        if world.t == t_stop:
            agents[1].close()  # AC2's agent is gone: no more commands, no more intents
            u_last = world.ac[2].last_issued
        wn.tick()
        wn.advance()
    plan = world.ac[2].plan  # the plan the world flew it on (decoded when its commands stopped)
    assert u_last != 0.0 and plan is not None and plan[0] == t_stop - 1  # its agent's last one
    res = world.result()
    t0, xy = plan  # published at t_stop - 1
    k0 = int(t_stop - t0)
    n_plan = len(xy) - 2 - k0 - world.ac[2].delay_steps  # ticks the plan could cover
    flown = res.states[2][int(t_stop) + world.ac[2].delay_steps:, :2]
    planned = xy[k0 + world.ac[2].delay_steps:]
    m = min(len(planned), n_plan)
    # it flew the plan: within the plan's own 1 s discretisation, where the plan still reaches
    assert float(np.max(np.hypot(*(flown[:m] - planned[:m]).T))) < 5.0
    u = res.applied[2]
    after = int(t_stop) + n_plan + world.ac[2].delay_steps  # the first level command, in effect
    assert np.all(u[after:] == 0.0)  # then wings level, not circling on the last turn rate
    w = res.summary()["without_command"]["2"]
    assert w["last_plan"] == n_plan and w["wings_level"] == len(u) - int(t_stop) - n_plan
    assert np.any(u[after - 20:after] != 0.0)  # the plan still turned just before
    missed = [e for e in res.events if e["kind"] == "command_missed"]
    assert missed and "its last plan" in missed[0]["detail"] and "wings level" in missed[-1]["detail"]
    for a in agents:
        a.close()


def test_a_sitl_aircraft_that_cannot_fly_fails_the_run(monkeypatch):
    """Not a plausible result: the run fails (RunFailed: daa run exits 1, a sweep records nothing)."""
    from daa import sitl
    from daa.runner import RunFailed

    def no_trim(*a, **k):
        raise RuntimeError("DHC6 does not trim at 900 kt")

    monkeypatch.setattr(sitl, "FixedWingSim", no_trim)
    with pytest.raises(RunFailed, match="aircraft 2: its SITL aircraft cannot be built: DHC6 does not trim"):
        run_inprocess(paper_encounter(90, 120, "partial", dynamics="sitl", duration=10.0, t_cpa=5.0))
