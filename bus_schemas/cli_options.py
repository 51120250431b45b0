"""The encounter options, declared once for `daa run`, `daa table` and `daa-world`.

Like zenoh-python's ``examples/common``: each option is a typed ``Annotated`` declaration that a
command puts in its signature (``track: Track = None``); every one defaults to None (or off), and
``world.encounter.build_scenario`` applies the defaults, so a default is written in one place and
"given on the command line" is simply "not None". Lives beside the wire formats because the world's
command and the user's command both declare them and may import nothing from each other's side.
"""
from __future__ import annotations

import functools
import inspect
from pathlib import Path
from typing import Annotated, List, Optional

import typer

from bus_schemas.vocabulary import DELAY_NAMES, DYNAMICS, EQUIPAGES, MAX_HORIZON, MIN_HORIZON, PAPER_HORIZON, \
    POLICIES, SIDED_HORIZON, SOLVERS

PANEL = "Encounter (a scenario file, or one of the paper's grid)"
LOGIC_PANEL = "Logic"


def _choices(values) -> str:
    return " | ".join(values)


ScenarioFile = Annotated[Optional[Path], typer.Option(
    "--scenario", "-s", rich_help_panel=PANEL,
    help="TOML scenario file: the whole encounter and its logic (beside it only --seed and --duration)")]
Track = Annotated[Optional[float], typer.Option(
    rich_help_panel=PANEL, help="AC2 relative track, deg (default 90; paper grid: 45, 90, 135, 180; others with "
                                "--any-geometry)")]
Speed = Annotated[Optional[float], typer.Option(
    rich_help_panel=PANEL, help="AC2 speed, kt (default 120; paper grid: 120 or 140; others with --any-geometry)")]
AnyGeometry = Annotated[bool, typer.Option(
    "--any-geometry", metavar="", rich_help_panel=PANEL, help="accept a track / speed outside the paper's grid")]
Delay = Annotated[Optional[str], typer.Option(
    rich_help_panel=PANEL, help=f"{_choices(DELAY_NAMES)} | seconds (default auto: 1 s; quick 4 s, slow 12 s, "
                                "stoch lognormal)")]
Equipage = Annotated[Optional[str], typer.Option(
    rich_help_panel=PANEL, help=f"{_choices(EQUIPAGES)} (default partial: only AC2 runs the logic)")]
SensorErrors = Annotated[bool, typer.Option(
    "--sensor-errors", metavar="", rich_help_panel=PANEL, help="AR(1) surveillance errors")]
Seed = Annotated[Optional[int], typer.Option(
    rich_help_panel=PANEL, help="seed of every random draw (default 0, or the scenario file's; recorded)")]
TCpa = Annotated[Optional[float], typer.Option(
    "--t-cpa", rich_help_panel=PANEL, help="planned closest approach, s (default 300)")]
Duration = Annotated[Optional[float], typer.Option(
    rich_help_panel=PANEL, help="simulated seconds (default 600, or the scenario file's)")]
Dynamics = Annotated[Optional[str], typer.Option(
    rich_help_panel=PANEL, help=f"{_choices(DYNAMICS)} (default unicycle, the paper's; sitl: every equipped "
                                "aircraft flies daa-sitl, JSBSim behind the MAVLink adapter, in GUIDED)")]

Logic = Annotated[Optional[str], typer.Option(
    rich_help_panel=LOGIC_PANEL, help="a preset (mpc, mpc-paper, acasxu) or any installed logic (default mpc; "
                                      "`daa logics` lists them)")]
LogicConfig = Annotated[Optional[Path], typer.Option(
    "--logic-config", metavar="FILE", rich_help_panel=LOGIC_PANEL,
    help="a logic configuration file (logic, policy, [settings]; the shape of bus_schemas/presets/*.toml), "
         "instead of --logic")]
Set = Annotated[Optional[List[str]], typer.Option(
    "--set", metavar="NAME=VALUE", rich_help_panel=LOGIC_PANEL,
    help="a logic setting, repeatable (checked by the logic's settings; `daa logics --settings NAME`)")]
Policy = Annotated[Optional[str], typer.Option(
    rich_help_panel=LOGIC_PANEL, help=f"{_choices(POLICIES)} (default: the logic's own)")]
Solver = Annotated[Optional[str], typer.Option(
    rich_help_panel=LOGIC_PANEL, help=f"MPC solver: {_choices(SOLVERS)} (default sqp, the fast path, for mpc; "
                                      "ipopt for mpc-paper); the MPC setting solver")]
Horizon = Annotated[Optional[int], typer.Option(
    rich_help_panel=LOGIC_PANEL, help=f"MPC horizon N, steps of 1 s ({MIN_HORIZON}-{MAX_HORIZON}; default "
                                      f"{SIDED_HORIZON} for mpc, {PAPER_HORIZON}, the paper's, for mpc-paper); "
                                      "the MPC setting horizon")]


# The encounter options of `daa run` and `daa-world`, in the order their help lists them
ENCOUNTER: tuple[tuple[str, object, object], ...] = (
    ("scenario", ScenarioFile, None), ("track", Track, None), ("speed", Speed, None),
    ("any_geometry", AnyGeometry, False), ("delay", Delay, None), ("equipage", Equipage, None),
    ("sensor_errors", SensorErrors, False), ("seed", Seed, None), ("t_cpa", TCpa, None),
    ("duration", Duration, None), ("dynamics", Dynamics, None), ("logic", Logic, None),
    ("logic_config", LogicConfig, None), ("settings", Set, None), ("policy", Policy, None),
    ("solver", Solver, None), ("horizon", Horizon, None),
)


def with_encounter_options(fn):
    """Give a command every encounter option (``ENCOUNTER``), before its own; the command receives
    them as one dict, ``encounter`` (``world.encounter.EncounterOptions.of`` reads it)."""
    sig = inspect.signature(fn)
    own = [p for p in sig.parameters.values() if p.name != "encounter"]
    added = [inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, annotation=ann, default=default)
             for name, ann, default in ENCOUNTER]

    @functools.wraps(fn)
    def command(*args, **kw):
        return fn(*args, encounter={name: kw.pop(name) for name, _, _ in ENCOUNTER}, **kw)

    command.__signature__ = sig.replace(parameters=added + [p.replace(kind=inspect.Parameter.KEYWORD_ONLY) for p in own])
    command.__annotations__ = {**{name: ann for name, ann, _ in ENCOUNTER},
                               **{k: v for k, v in fn.__annotations__.items() if k != "encounter"}}
    return command
