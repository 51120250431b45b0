"""The scenario of a command line: a file, or one encounter of the paper's grid with a logic.

`daa run` and `daa-world` declare the same options (``bus_schemas.cli_options``) and both build
their scenario here, so an option means the same in both and its default is applied once.
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields
from pathlib import Path

from bus_schemas.logics import Preset, choose, choose_with
from bus_schemas.vocabulary import DYNAMICS, EQUIPAGES, POLICIES, SITL, SOLVERS, delay_value, one_of
from world.grid import AC2_SPEEDS_KT, DURATION_S, RELATIVE_TRACKS_DEG, T_CPA_S, check_on_grid, paper_encounter
from world.scenario import Scenario, load_scenario, scenario_from_dict, to_toml_dict

DEFAULT_LOGIC = "mpc"  # the preset flown when no logic is named (bus_schemas/presets/mpc.toml)
DEFAULT_TRACK_DEG = RELATIVE_TRACKS_DEG[1]  # 90 deg: the README's first encounter
DEFAULT_SPEED_KT = AC2_SPEEDS_KT[0]  # 120 kt
DEFAULT_EQUIPAGE = EQUIPAGES[0]  # partial
DEFAULT_DELAY = "auto"
# Options a scenario file sets itself: given beside --scenario they would be ignored, so they are refused
FILE_SETS = ("track", "speed", "any_geometry", "delay", "equipage", "sensor_errors", "t_cpa", "dynamics", "logic",
             "logic_config", "settings", "policy", "solver", "horizon")


@dataclass
class EncounterOptions:
    """The encounter options of a command line (None / off: not given)."""

    scenario: Path | None = None
    track: float | None = None
    speed: float | None = None
    any_geometry: bool = False
    delay: str | None = None
    equipage: str | None = None
    sensor_errors: bool = False
    seed: int | None = None
    t_cpa: float | None = None
    duration: float | None = None
    dynamics: str | None = None
    logic: str | None = None
    logic_config: Path | None = None
    settings: list[str] = field(default_factory=list)  # --set NAME=VALUE
    policy: str | None = None
    solver: str | None = None
    horizon: int | None = None

    @classmethod
    def of(cls, values: dict) -> "EncounterOptions":
        """From a command's parameters (its other options are ignored)."""
        names = {f.name for f in fields(cls)}
        kw = {k: v for k, v in values.items() if k in names}
        if kw.get("settings") is None:
            kw["settings"] = []
        return cls(**kw)

    def given(self, names) -> list[str]:
        return [n for n in names if getattr(self, n) not in (None, False, [], ())]


def logic_choice(o: EncounterOptions) -> tuple[Preset, dict]:
    """The preset the options name (``--logic`` or ``--logic-config``) and its settings with
    ``--set``, ``--solver`` and ``--horizon`` laid over them, checked by the logic's model."""
    extra = {}
    if o.solver is not None or o.horizon is not None:
        named = choose(str(o.logic_config)) if o.logic_config is not None else choose(o.logic or DEFAULT_LOGIC)
        if named.logic != "mpc":
            raise ValueError(f"--solver / --horizon are settings of the MPC (logic mpc), not of {named.logic}")
        if o.solver is not None:
            extra["solver"] = one_of("--solver", o.solver, SOLVERS)
        if o.horizon is not None:
            extra["horizon"] = o.horizon
    return choose_with(o.logic, None if o.logic_config is None else str(o.logic_config), o.settings, extra,
                       DEFAULT_LOGIC)


def build_scenario(o: EncounterOptions) -> Scenario:
    """The scenario of the options; ValueError (or ScenarioError / LogicError, both ValueErrors)
    names a bad one."""
    if o.scenario is not None:
        clash = o.given(FILE_SETS)
        if clash:
            raise ValueError(f"--scenario sets the whole encounter and its logic; "
                             f"{', '.join('--' + ('set' if n == 'settings' else n.replace('_', '-')) for n in clash)} "
                             "would be ignored: set it in the file instead")
        sc = load_scenario(o.scenario)
        over = {k: v for k, v in (("seed", o.seed), ("duration_s", o.duration)) if v is not None}
        return scenario_from_dict({**to_toml_dict(sc), **over}, str(o.scenario)) if over else sc
    equipage = one_of("--equipage", o.equipage or DEFAULT_EQUIPAGE, EQUIPAGES)
    dynamics = one_of("--dynamics", o.dynamics or DYNAMICS[0], DYNAMICS)
    if o.policy is not None:
        one_of("--policy", o.policy, POLICIES)
    track = DEFAULT_TRACK_DEG if o.track is None else o.track
    speed = DEFAULT_SPEED_KT if o.speed is None else o.speed
    check_on_grid(track, speed, o.any_geometry)
    for name, v in (("--t-cpa", o.t_cpa), ("--duration", o.duration)):
        if v is not None and not (0 < v < float("inf")):
            raise ValueError(f"{name} must be a positive number of seconds, got {v}")
    p, settings = logic_choice(o)
    return paper_encounter(track, speed, equipage, delay=delay_value(o.delay or DEFAULT_DELAY),
                           sensor_errors=o.sensor_errors, seed=o.seed or 0, logic=p.logic,
                           policy=o.policy or p.resolved_policy(), logic_settings=settings,
                           t_cpa=T_CPA_S if o.t_cpa is None else o.t_cpa,
                           duration=DURATION_S if o.duration is None else o.duration,
                           dynamics=SITL if dynamics == SITL else None)


def describe_logic(sc: Scenario) -> str:
    """``logic=mpc/sided policy=predict``: the logic, its MPC variant where it has one, the policy."""
    variant = f"/{sc.logic_settings['variant']}" if "variant" in sc.logic_settings else ""
    return f"logic={sc.logic}{variant}  policy={sc.policy}"


__all__ = ["EncounterOptions", "build_scenario", "logic_choice", "describe_logic"]
