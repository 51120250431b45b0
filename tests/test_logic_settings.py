"""One typed configuration path: a logic's settings are checked where they are read (a scenario
file, a command line, a preset file, the agent's config), reach the logic unchanged, and are
recorded with every default resolved; the registry names what it cannot use."""
from __future__ import annotations

import math
from importlib import metadata

import pytest
from typer.testing import CliRunner

from bus_schemas import logics
from bus_schemas.logic_settings import SIDED_R, MpcSettings
from bus_schemas.logics import LogicError, LogicSpec, choose_with
from world.scenario import ScenarioError, load_scenario, scenario_from_dict, to_toml_dict

SCEN = """
name = "x"
duration_s = 20
logic = "{logic}"
{extra}
[[aircraft]]
id = 1
x_m = 0.0
y_m = 0.0
track_deg = 0
speed_kt = 120
route = [ {{ x_m = 0.0, y_m = 10000.0, track_deg = 0 }} ]
"""


def _file(tmp_path, logic="mpc", extra=""):
    f = tmp_path / "s.toml"
    f.write_text(SCEN.format(logic=logic, extra=extra))
    return f


def test_a_scenario_with_horizon_5_is_refused_at_load_naming_the_field(tmp_path):
    with pytest.raises(ScenarioError, match=r"logic_settings: .*horizon: Input should be greater than or equal to 10"):
        load_scenario(_file(tmp_path, extra="[logic_settings]\nhorizon = 5\n"))


def test_a_setting_that_does_not_exist_is_refused_naming_it(tmp_path):
    with pytest.raises(ScenarioError, match="horizn: Extra inputs are not permitted"):
        load_scenario(_file(tmp_path, extra="[logic_settings]\nhorizn = 200\n"))
    with pytest.raises(ScenarioError, match="horizon: Extra inputs are not permitted"):  # not an ACAS Xu setting
        load_scenario(_file(tmp_path, logic="acasxu", extra="[logic_settings]\nhorizon = 200\n"))
    with pytest.raises(ScenarioError, match="unknown logic 'nope'"):
        load_scenario(_file(tmp_path, logic="nope"))


def test_the_old_keys_say_what_replaced_them(tmp_path):
    with pytest.raises(ScenarioError, match=r"variant is no longer a scenario key: use \[logic_settings\] variant"):
        load_scenario(_file(tmp_path, extra='variant = "paper"\n'))
    with pytest.raises(ScenarioError, match=r"logic_params is no longer a scenario key"):
        load_scenario(_file(tmp_path, extra="[logic_params]\nhorizon = 200\n"))


def test_settings_are_held_resolved_and_round_trip(tmp_path):
    sc = load_scenario(_file(tmp_path, extra='[logic_settings]\nvariant = "paper"\nhorizon = 60\n'))
    # every default of the paper variant resolved, so a run's recorded settings are complete
    assert sc.logic_settings == {"variant": "paper", "solver": "ipopt", "horizon": 60, "r": 1000.0, "cross_ratio": 1.0,
                                 "cost": "track", "q": 500.0, "q_f": 500.0, "side_shape": "band", "separation_margin_m": 0.0,
                                 "share_reference": "intent", "delay_estimate": "nominal", "coordination": False, "plan_conflicts": False,
                                 "disk": True, "turn_accel_deg": 0.0, "reference": "intent", "funnel_rho": 3.0,
                                 "funnel_rho_equipped": 1.0}
    assert scenario_from_dict(to_toml_dict(sc)) == sc
    # an aircraft flying another logic has its own settings, checked against that logic
    data = to_toml_dict(sc)
    data["aircraft"][0] |= {"logic": "acasxu", "logic_settings": {"multi_threat": "worst"}}
    other = scenario_from_dict(data)
    assert other.aircraft_settings(other.aircraft[0]) == {"tau_index": 0, "multi_threat": "worst",
                                                          "coordination": False, "resume": "direct"}
    data["aircraft"][0]["logic_settings"] = {"multi_threat": "max"}
    with pytest.raises(ScenarioError, match="aircraft id 1: logic acasxu settings: multi_threat"):
        scenario_from_dict(data)


def test_the_variant_defaults_are_those_the_mpc_flew_before():
    s = MpcSettings()
    assert (s.solver, s.r, s.cross_ratio, s.disk, s.turn_accel_deg, s.reference) == \
        ("sqp", SIDED_R, 0.01, False, 2.0, "route")
    with pytest.raises(ValueError, match="solver 'sqp' solves the sided variant"):
        MpcSettings(variant="paper", solver="sqp")
    with pytest.raises(ValueError, match="no disk constraint"):
        MpcSettings(disk=True)


def test_the_settings_reach_the_logic_unchanged():
    from agent.logic import LogicSetup, build_logic
    from world.engine import World
    from world.grid import paper_encounter

    sc = paper_encounter(90, 120, "all", logic_settings={"horizon": 80, "funnel_rho": 2.0, "sqp_max_iter": 5})
    cfg = World(sc).agent_config(2)
    assert cfg.settings == sc.logic_settings
    logic = build_logic(cfg)
    assert logic.p.horizon == 80 and logic.cfg.funnel_rho == 2.0 and logic.cfg.sqp.max_iter == 5
    assert logic.cfg.mpc.max_turn_accel == pytest.approx(math.radians(2.0)) and logic.publishes_plan
    assert LogicSetup.of(cfg).initial.x == cfg.initial.x


def test_the_agent_names_a_logic_it_does_not_know():
    import dataclasses

    from agent.logic import build_logic
    from world.engine import World
    from world.grid import paper_encounter

    cfg = dataclasses.replace(World(paper_encounter(90, 120)).agent_config(2), logic="nope")
    with pytest.raises(LogicError, match="unknown logic 'nope'"):
        build_logic(cfg)


def test_a_logic_configuration_file_and_set(tmp_path):
    f = tmp_path / "long.toml"
    f.write_text('description = "longer"\nlogic = "mpc"\n[settings]\nhorizon = 200\n')
    p, settings = choose_with(None, str(f), ["funnel_rho=2.5"])
    assert p.name == "long" and p.resolved_policy() == "predict" and settings["horizon"] == 200
    assert settings["funnel_rho"] == 2.5
    f.write_text('logic = "mpc"\n[settings]\nhorizon = 5\n')
    with pytest.raises(LogicError, match=f"{f}: logic mpc settings: horizon"):
        choose_with(None, str(f))
    f.write_text('logic = "mpc"\npolicy = "later"\n')
    with pytest.raises(LogicError, match="policy"):
        choose_with(None, str(f))
    with pytest.raises(LogicError, match="both name the logic"):
        choose_with("mpc", str(f))
    _, s = choose_with("acasxu", None, ["multi_threat=worst", "tau_index=2"])
    assert s == {"tau_index": 2, "multi_threat": "worst", "coordination": False, "resume": "direct"}


def test_the_cli_shares_one_set_of_encounter_options(tmp_path):
    from daa.cli import app
    from world.main import build_scenario, parse_args

    # daa-world takes the grid options of daa run, with the same defaults
    sc = build_scenario(parse_args(["--horizon", "200", "--t-cpa", "150", "--duration", "300"]))
    assert sc.logic_settings["horizon"] == 200 and sc.duration_s == 300.0
    assert sc.aircraft[1].x_m == pytest.approx(-150.0 * 120 * 1852 / 3600)  # AC2 (track 90): west of the CPA at 150 s
    r = CliRunner().invoke(app, ["run", "--t-cpa", "150", "--duration", "300", "--out", str(tmp_path / "r.json")])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(app, ["run", "--horizon", "5"])
    assert r.exit_code == 2 and "horizon" in r.output
    r = CliRunner().invoke(app, ["run", "--logic", "acasxu", "--solver", "sqp"])
    assert r.exit_code == 2 and "settings of the MPC" in r.output


class _FakeEntryPoint:
    def __init__(self, name, value, obj):
        self.name, self.value, self._obj, self.dist = name, value, obj, None

    def load(self):
        if isinstance(self._obj, Exception):
            raise self._obj
        return self._obj


def test_the_registry_names_what_it_cannot_use(monkeypatch):
    from bus_schemas.logic_settings import NoSettings

    good = LogicSpec("mine", NoSettings, "agent.core:build_route_follower")
    eps = [_FakeEntryPoint("mine", "pkg:SPEC", good), _FakeEntryPoint("broken", "pkg:X", ImportError("no module pkg")),
           _FakeEntryPoint("mpc", "pkg:MPC", good), _FakeEntryPoint("odd", "pkg:ODD", 42)]
    monkeypatch.setattr(metadata, "entry_points", lambda group: eps if group == logics.ENTRY_POINT_GROUP else [])
    logics.refresh()
    try:
        assert "mine" in logics.logic_names() and logics.logic_spec("mpc").source == "built-in"
        with pytest.raises(LogicError, match="cannot be loaded: ImportError: no module pkg"):
            logics.logic_spec("broken")
        assert "is ignored: 'mpc' is already the built-in logic" in logics._registry()[1]["mpc"]
        with pytest.raises(LogicError, match="not a bus_schemas.logics.LogicSpec"):
            logics.logic_spec("odd")
        assert logics.preset("mine").logic == "mine"
    finally:
        monkeypatch.undo()
        logics.refresh()
    with pytest.raises(LogicError, match="name 'Bad Name' must match"):
        LogicSpec("Bad Name", NoSettings, "a:b")
    with pytest.raises(LogicError, match="factory must be 'module:callable'"):
        LogicSpec("ok", NoSettings, "nocolon")
