"""`daa`: the user's command. Runs one encounter or the paper's Table 1, in this process.

Exit codes: the table of ``bus_schemas.exit_codes``, shared by every command of the project
(0 ok, 1 failed, 2 bad input, 3 degraded, 130 / 143 interrupted).
"""
from __future__ import annotations

import contextlib
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Optional

import typer

from bus_schemas import cli_options as opt
from bus_schemas import exit_codes
from bus_schemas.cli_app import App
from world.encounter import EncounterOptions, build_scenario, describe_logic

app = App(no_args_is_help=True,
          help="Intent-aware MPC detect-and-avoid vs ACAS Xu: encounters, Table 1, figures.")

EXIT_BAD_INPUT = exit_codes.BAD_INPUT
EXIT_DEGRADED = exit_codes.DEGRADED


def _version_cb(value: bool) -> None:
    if value:
        from world.provenance import package_version

        typer.echo(f"daa {package_version()}")
        raise typer.Exit()


@app.callback()
def _main_options(version: bool = typer.Option(False, "--version", metavar="", callback=_version_cb, is_eager=True,
                                               help="print the version and exit")) -> None:
    """Intent-aware MPC detect-and-avoid vs ACAS Xu: encounters, Table 1, figures."""


def _fail(message: str) -> None:
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(EXIT_BAD_INPUT)


def _use_acasxu_dir(folder: Optional[Path]) -> None:
    """The network folder setting: every agent (and every sweep worker) reads DAA_ACASXU_DIR."""
    if folder is not None:
        if not folder.is_dir():  # named as the user gave it: the option, or the environment variable
            given = not any(a == "--acasxu-dir" or a.startswith("--acasxu-dir=") for a in sys.argv[1:]) \
                and os.environ.get("DAA_ACASXU_DIR") == str(folder)
            _fail(f"{'DAA_ACASXU_DIR (environment)' if given else '--acasxu-dir'}: no such folder: {folder}")
        os.environ["DAA_ACASXU_DIR"] = str(folder.resolve())


def _metrics_line(m) -> str:
    return (f"LDWC {'yes' if m.ldwc else 'no'}  NMAC {'yes' if m.nmac else 'no'}  "
            f"HMD {m.hmd_m:.0f} m  AFD {m.afd_m:.0f} m")


@contextlib.contextmanager
def _progress(sc):
    """A progress bar of simulated time on a terminal's stderr (none when stderr is not a terminal:
    logs and pipes get only the result lines). Yields the run's on_step callback."""
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    console = Console(stderr=True)
    with Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("t = {task.completed:.0f} / "
                  "{task.total:.0f} s"), TimeElapsedColumn(), console=console, transient=True,
                  disable=not console.is_terminal) as bar:
        task = bar.add_task(sc.name, total=sc.duration_s)
        yield lambda world, _decisions: bar.update(task, completed=world.t)


@app.command()
@opt.with_encounter_options
def run(
    encounter: dict,
    acasxu_dir: Optional[Path] = typer.Option(None, "--acasxu-dir", envvar="DAA_ACASXU_DIR",
                                              help="folder of the ACAS Xu .nnet files (default ../shared/acasxu)"),
    plot: Optional[Path] = typer.Option(None, help="write the run's figure (PNG) to this file"),
    out: Optional[Path] = typer.Option(None, help="write the run's results (JSON) to this file"),
    trajectories: bool = typer.Option(False, "--trajectories", metavar="", help="with --out: also every step's true state, "
                                      "planned position and the commands issued and in effect (SI units)"),
    record: Optional[Path] = typer.Option(None, help="record the run in Rerun to this .rrd file (see `daa review`)"),
) -> None:
    """Run one encounter and print its metrics."""
    options = EncounterOptions.of(encounter)
    if trajectories and out is None:
        _fail("--trajectories goes into the --out file: give --out too")
    _use_acasxu_dir(acasxu_dir)
    from daa.runner import run_inprocess
    try:
        sc = build_scenario(options)
    except ValueError as err:  # ScenarioError and LogicError too: each names its field
        _fail(str(err))
    t0 = time.perf_counter()
    from daa.runner import RunFailed

    try:
        with _progress(sc) as on_step:
            if record is not None:
                from daa.recording import record_run

                res = record_run(sc, record, on_step=on_step)
            else:
                res = run_inprocess(sc, on_step=on_step)
    except RunFailed as err:
        typer.echo(f"error: the run failed, no result: {err}", err=True)
        raise typer.Exit(1)
    wall = time.perf_counter() - t0
    typer.echo(f"{sc.name}  {describe_logic(sc)}  delay={sc.delay}  seed={sc.seed}")
    typer.echo(_metrics_line(res.metrics) + f"  ({wall:.1f} s wall)")
    summary = res.summary()
    summary["settings"] = res.scenario
    from world.provenance import provenance

    summary["provenance"] = provenance()
    if out is not None:
        if trajectories:
            summary["trajectory"] = res.trajectory()
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(summary, indent=1))
        typer.echo(f"results: {out}")
    if plot is not None:
        from daa.plots import run_figure

        plot.parent.mkdir(parents=True, exist_ok=True)
        run_figure(res, plot, f"{sc.name}  {describe_logic(sc)}  delay {sc.delay}  —  "
                   + _metrics_line(res.metrics))
        typer.echo(f"figure: {plot}")
    if record is not None:
        typer.echo(f"recording: {record}  (open it with `daa review {record}`)")
    if res.degraded:
        typer.echo(f"warning: degraded run ({', '.join(res.degraded)}): clipped {summary['commands_clipped']}, "
                   f"refused {summary['commands_refused']}, solver fallbacks {summary['solver_fallbacks']}", err=True)
        raise typer.Exit(EXIT_DEGRADED)


@app.command()
def fly(
    autopilot: str = typer.Option(..., metavar="URL", help="the autopilot's MAVLink address (pymavlink URL), e.g. "
                                  "udpin:0.0.0.0:14550 or tcp:127.0.0.1:5760 (ArduPlane SITL's SERIAL0)"),
    track: float = typer.Option(90.0, help="AC2's (the autopilot's) track relative to the intruder's, deg clockwise"),
    equipage: str = typer.Option("partial", help="partial: the intruder has no DAA | all: it flies the logic too"),
    intruder_speed_kt: Optional[float] = typer.Option(None, "--intruder-speed-kt",
                                                      help="the intruder's speed, kt (default: the autopilot's)"),
    t_cpa: float = typer.Option(300.0, "--t-cpa", help="planned closest approach, s after the autopilot is ready"),
    duration: float = typer.Option(600.0, help="seconds of the autopilot's clock to fly"),
    logic: str = typer.Option("mpc", help="the logic AC2 (and an equipped intruder) flies: a preset, a logic, or a "
                              "logic configuration file"),
    cruise_mps: float = typer.Option(25.0, "--cruise-mps", help="AIRSPEED_CRUISE set before the take-off, m/s"),
    takeoff_alt_m: float = typer.Option(100.0, "--takeoff-alt-m", help="TKOFF_ALT: the climb before GUIDED, m above home"),
    fix_timeout_s: float = typer.Option(60.0, "--fix-timeout-s", help="autopilot seconds to wait for a GPS fix"),
    mavlink_key: Optional[Path] = typer.Option(None, "--mavlink-key", metavar="FILE",
                                               help="MAVLink 2 signing secret shared with the autopilot (`daa keys`)"),
    out: Optional[Path] = typer.Option(None, help="write the run's results (JSON) to this file, also when it fails"),
) -> None:
    """Fly a paper encounter around a real MAVLink autopilot (AC2), from the ground: take-off, GUIDED,
    the encounter built where it is, the world on its clock (daa/fly.py)."""
    from bus_schemas.logics import LogicError, choose
    from bus_schemas.units import KT
    from daa.fly import (ExternalAutopilot, TakeoffFailed, TakeoffPlan, connect_and_get_airborne, encounter_around,
                         ready_here, warm_up)
    from daa.runner import RunFailed, run_inprocess
    from world.provenance import provenance

    from bus_schemas.vocabulary import EQUIPAGES

    if equipage not in EQUIPAGES:
        _fail(f"--equipage must be one of {', '.join(EQUIPAGES)}, got {equipage!r}")
    for name, v in (("--track", track), ("--t-cpa", t_cpa), ("--duration", duration), ("--cruise-mps", cruise_mps),
                    ("--takeoff-alt-m", takeoff_alt_m), ("--fix-timeout-s", fix_timeout_s)):
        if not math.isfinite(v) or (name != "--track" and v <= 0):
            _fail(f"{name} must be a finite number{'' if name == '--track' else ' > 0'}, got {v}")
    if intruder_speed_kt is not None and not (math.isfinite(intruder_speed_kt) and intruder_speed_kt > 0):
        _fail(f"--intruder-speed-kt must be a positive number, got {intruder_speed_kt}")
    try:
        preset = choose(logic)
        settings = preset.resolved_settings().as_wire()
    except LogicError as err:
        _fail(str(err))
    key = None
    if mavlink_key is not None:
        from bus_schemas.security import CredentialsError, read_mavlink_key

        try:
            key = read_mavlink_key(mavlink_key)
        except CredentialsError as err:
            _fail(f"--mavlink-key: {err}")

    def failed(reason: str, steps: int = 0, extra: dict | None = None) -> None:
        typer.echo(f"error: the run failed: {reason}", err=True)
        if out is not None:
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_text(json.dumps({"status": "failed", "reason": reason, "steps_flown": steps, **(extra or {}),
                                       "provenance": provenance()}, indent=1))
            typer.echo(f"results: {out}")
        raise typer.Exit(exit_codes.FAILED)

    plan = TakeoffPlan(cruise_mps=cruise_mps, takeoff_alt_m=takeoff_alt_m, fix_timeout_s=fix_timeout_s)
    typer.echo(f"connecting to the autopilot at {autopilot}; getting it airborne (fix, TAKEOFF, arm, climb, GUIDED)")
    try:
        link, ready = connect_and_get_airborne(autopilot, plan, key)
    except (TakeoffFailed, OSError) as err:
        failed(str(err))
    typer.echo(f"ready at {ready.lat_deg:.6f}, {ready.lon_deg:.6f}, {ready.alt_m:.0f} m, "
               f"track {(90 - math.degrees(ready.sigma)) % 360:.0f} deg, {ready.speed:.1f} m/s")
    def encounter(r):
        return encounter_around(r, track, equipage=equipage, t_cpa=t_cpa, duration=duration,
                                intruder_speed=None if intruder_speed_kt is None else intruder_speed_kt * KT,
                                logic=preset.logic, policy=preset.policy, logic_settings=settings)
    try:
        encounter(ready)
        warm_up(preset.logic)  # the slow first builds, before the start is taken: it flies on meanwhile
        ready = ready_here(link)
        sc = encounter(ready)
    except (ValueError, TakeoffFailed) as err:
        link.close()
        failed(str(err))
    ext = ExternalAutopilot(link, ready.alt_m)
    try:
        res = run_inprocess(sc, "fly", external={2: ext})
    except RunFailed as err:
        failed(str(err), ext.steps, {"autopilot": ext.report(), "settings": sc.name})
    finally:
        ext.close()
    summary = res.summary()
    summary["autopilot"] = ext.report()
    summary["settings"] = res.scenario
    summary["provenance"] = provenance()
    typer.echo(f"{sc.name}  {describe_logic(sc)}  on the autopilot's clock (speed-up {summary['autopilot']['speed_up']})")
    typer.echo(_metrics_line(res.metrics))
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(summary, indent=1))
        typer.echo(f"results: {out}")
    if res.degraded:
        typer.echo(f"warning: degraded run ({', '.join(res.degraded)})", err=True)
        raise typer.Exit(EXIT_DEGRADED)


@app.command()
def table(
    rows: str = typer.Option("deterministic", help="deterministic (6 rows) | stochastic (10) | all (16) | row ids "
                             "such as auto-nosens-partial,stoch-sens-all (DELAY-sens|nosens-partial|all)"),
    acasxu_dir: Optional[Path] = typer.Option(None, "--acasxu-dir", envvar="DAA_ACASXU_DIR",
                                              help="folder of the ACAS Xu .nnet files (default ../shared/acasxu)"),
    logic: Optional[str] = typer.Option(None, rich_help_panel=opt.LOGIC_PANEL,
                                        help="comma-separated presets or installed logics: mpc, mpc-paper, acasxu, "
                                             "... (`daa logics`; default mpc, or none beside --logic-config)"),
    logic_config: Optional[list[Path]] = typer.Option(None, "--logic-config", metavar="FILE",
                                                      rich_help_panel=opt.LOGIC_PANEL,
                                                      help="a logic configuration file as one more column (its "
                                                           "name: the file's name key or stem), repeatable"),
    out: Path = typer.Option(Path("results/table"), help="output folder (runs.jsonl, table.md/.csv/.tex/.json)"),
    workers: int = typer.Option(2, min=1, help="worker processes of the embedded Dask LocalCluster"),
    scheduler: Optional[str] = typer.Option(None, help="tcp://host:8786: run on this Dask cluster instead "
                                            "(its workers need this package and, for acasxu, the networks)"),
    encounters: Optional[str] = typer.Option(None, help="TRACK/SPEED pairs, e.g. 90/120,180/140 (default: the 8)"),
    any_geometry: opt.AnyGeometry = False,
    seeds: int = typer.Option(10, min=1, help="Monte Carlo runs (seeds 0..N-1) per encounter of a stochastic row"),
    t_cpa: opt.TCpa = None,
    duration: opt.Duration = None,
    trajectories: bool = typer.Option(False, "--trajectories", metavar="", help="also store each run's trajectories in "
                                      "runs.jsonl (about 40 kB a run; `daa figures --results` reuses them)"),
    plot: bool = typer.Option(False, "--plot", metavar="", help="also write the 2x2 trajectory panels per row"),
    solver: opt.Solver = None,
    horizon: opt.Horizon = None,
    dynamics: opt.Dynamics = None,
    bound_dir: Optional[Path] = typer.Option(None, "--bound", help="a `daa bound` output folder: adds each "
                                             "logic's mean AFD / full-information bound per row"),
    only_done: bool = typer.Option(False, "--only-done", metavar="", help="run nothing: aggregate the runs already in "
                                   "OUT/runs.jsonl (also while a sweep is writing it); incomplete rows are named"),
) -> None:
    """Run the paper's Table 1 rows on Dask; print Markdown beside the paper's figures; write CSV/LaTeX/JSON.

    Each finished run is appended to OUT/runs.jsonl at once (key, seed, settings, metrics); an
    interrupted table (Ctrl-C, kill) resumes where it stopped when run again with the same OUT.
    """
    _use_acasxu_dir(acasxu_dir)
    from daa import table as tb
    from daa.sweep import SweepError
    from world.provenance import provenance

    from bus_schemas.vocabulary import DYNAMICS, SITL, one_of

    if logic is None:
        logic = "" if logic_config else "mpc"
    logics = [s.strip() for s in logic.split(",") if s.strip()]
    configs = {}
    try:
        for lg in logics:
            tb.table_logic(lg)  # a preset or an installed logic, else named
        for f in logic_config or []:
            label, cf = tb.user_logic(str(f))
            if label in logics or label in configs:
                raise ValueError(f"--logic-config {f}: its name {label!r} is already a column; give it another "
                                 "(name = ... in the file)")
            configs[label] = cf
        logics += list(configs)
        if not logics:
            raise ValueError("--logic: give at least one logic")
        row_keys = tb.rows_named(rows)
        enc = tb.encounters_named(encounters, any_geometry)
        for name, v in (("--t-cpa", t_cpa), ("--duration", duration)):
            if v is not None and not (0 < v < float("inf")):
                raise ValueError(f"{name} must be a positive number of seconds, got {v}")
        dyn = one_of("--dynamics", dynamics or DYNAMICS[0], DYNAMICS)
        dyn = SITL if dyn == SITL else None
        # --solver / --horizon: checked against each MPC logic asked for (the others ignore them)
        specs = tb.specs_for(row_keys, logics, seeds, encounters=enc, t_cpa=t_cpa, duration=duration,
                             solver=solver, horizon=horizon, dynamics=dyn, configs=configs)
        for s in {s.logic: s for s in specs}.values():
            s.scenario()  # each logic's settings with --solver / --horizon, refused here if bad
    except ValueError as err:  # LogicError and ScenarioError too: each names its field
        _fail(str(err))
    bounds = None
    if bound_dir is not None:
        from daa.bound import BoundError, load_bounds

        try:
            bounds = load_bounds(bound_dir)
        except BoundError as err:
            _fail(f"--bound: {err}")
        missing = sorted({s.scenario().name for s in specs} - {k for k, b in bounds.items() if "afd_bound_m" in b})
        if missing:
            _fail(f"--bound: {bound_dir} has no bound for {', '.join(missing)} (run `daa bound --out {bound_dir}`)")
    t0 = time.perf_counter()
    incomplete = {}
    if only_done:
        from daa.sweep import RUNS_FILE, load_done

        recs = load_done(out / RUNS_FILE)
        planned = specs
        specs = [s for s in specs if s.key in recs]
        if not specs:
            _fail(f"--only-done: no finished run of these rows in {out / RUNS_FILE}")
        for s in planned:
            rid = f"{tb.row_id((s.delay, s.sensor_errors, s.equipage))} {s.logic}"
            n_done, n_all = incomplete.get(rid, (0, 0))
            incomplete[rid] = (n_done + (s.key in recs), n_all + 1)
        incomplete = {k: v for k, v in incomplete.items() if v[0] < v[1]}
    else:
        try:
            recs = tb.run_specs(specs, out, workers, progress=True, scheduler=scheduler, trajectories=trajectories)
        except SweepError as err:
            typer.echo(f"error: {err}", err=True)
            raise typer.Exit(1)
    rows_out = tb.aggregate(specs, recs, bounds)
    first = {s.logic: s for s in reversed(specs)}
    settings = {"rows": rows, "logics": {lg: {"logic": first[lg].preset.logic, "policy": first[lg].policy
                                              or first[lg].preset.resolved_policy(),
                                              "settings": first[lg].scenario().logic_settings}
                                         for lg in logics if lg in first}, "workers": workers,
                "solver": {lg: tb.mpc_solver(lg, solver, configs.get(lg)) for lg in logics},
                "horizon": horizon or "each logic's own",
                "dynamics": dyn or "unicycle",
                "scheduler": scheduler or "LocalCluster",
                "grid": "paper §IV: AC2 relative track 45/90/135/180 deg x 120/140 kt, planned CPA at 300 s",
                "encounters": encounters or "all 8", "t_cpa_s": t_cpa, "duration_s": duration,
                "seeds": f"deterministic rows: seed 0; stochastic rows: seeds 0-{seeds - 1}",
                "wall_s": time.perf_counter() - t0, "bound": str(bound_dir) if bound_dir else None,
                "provenance": provenance(),
                "incomplete_rows": {k: f"{a} of {b} runs" for k, (a, b) in incomplete.items()}}
    md = tb.write_outputs(rows_out, recs, logics, out, settings)
    if incomplete:
        md += "\n\nIncomplete rows (aggregated over the runs finished so far): " + "; ".join(
            f"{k}: {a} of {b} runs" for k, (a, b) in incomplete.items())
        (out / "table.md").write_text(md + "\n")
    typer.echo(md)
    typer.echo(f"\nwritten: {out}/table.md, table.csv, table.tex, table.json, runs.jsonl")
    if plot:
        _row_panels(specs, out)
    degraded = [s.key for s in specs if recs[s.key].get("status", "ok") != "ok"]
    if degraded:
        typer.echo(f"warning: {len(degraded)} degraded run(s) (their status and reasons are in runs.jsonl; "
                   f"counted per row in table.csv): {', '.join(degraded[:5])}{' ...' if len(degraded) > 5 else ''}",
                   err=True)
        raise typer.Exit(EXIT_DEGRADED)


@app.command()
def traffic(
    densities: str = typer.Option("50,100,200,300", help="aircraft per 10,000 NM², comma-separated: the mean "
                                  "number in the airspace (100 is 4.5 aircraft in the default 12 NM circle)"),
    seeds: int = typer.Option(5, min=1, help="traffic draws (seeds 0..N-1) per density"),
    logic: str = typer.Option("mpc,acasxu", rich_help_panel=opt.LOGIC_PANEL,
                              help="comma-separated presets or installed logics (`daa logics`); the same "
                                   "traffic is always flown with none too, the domino effect's base"),
    radius_nm: float = typer.Option(12.0, "--radius-nm", help="the airspace: a circle of this radius (NM)"),
    duration: float = typer.Option(900.0, help="s of each run"),
    equipped_share: float = typer.Option(1.0, help="share of flights with the logic (the rest fly their route blind)"),
    delay: str = typer.Option("auto", help="response delay: auto | quick | slow | stoch | seconds"),
    sensor_errors: bool = typer.Option(False, "--sensor-errors", metavar="", help="AR(1) sensor errors (paper §II-C)"),
    surveillance_range_nm: Optional[float] = typer.Option(None, "--surveillance-range-nm",
                                                          help="each aircraft observes the others within this range "
                                                               "only (default: every aircraft, as the paper)"),
    out: Path = typer.Option(Path("results/traffic"), help="output folder (runs.jsonl, traffic.md/.json/.png)"),
    workers: int = typer.Option(2, min=1, help="worker processes of the embedded Dask LocalCluster"),
    scheduler: Optional[str] = typer.Option(None, help="tcp://host:8786: run on this Dask cluster instead"),
    acasxu_dir: Optional[Path] = typer.Option(None, "--acasxu-dir", envvar="DAA_ACASXU_DIR",
                                              help="folder of the ACAS Xu .nnet files (default ../shared/acasxu)"),
    emit: Optional[Path] = typer.Option(None, "--emit", metavar="FILE", help="write the scenario of the first "
                                        "density and seed 0 for the first logic as TOML (for `daa run` or "
                                        "`daa-world`) and stop"),
    only_done: bool = typer.Option(False, "--only-done", metavar="", help="run nothing: aggregate every run in "
                                   "OUT/runs.jsonl, whatever code made it (each run's key names its code)"),
) -> None:
    """A density experiment: random traffic entering and leaving a circular airspace, per logic and density.

    Counts, from truth, conflicts (predicted losses of well clear within 180 s, once per pair and
    encounter), losses of well clear and of rho, NMACs, the AFD per flight, and the domino effect
    against the same traffic flown with no logic. Runs go through the Dask sweep and resume by key.
    """
    _use_acasxu_dir(acasxu_dir)
    from daa import traffic as tr
    from daa.sweep import SweepError
    from world.provenance import provenance
    from world.scenario import ScenarioError, dump_toml
    from world.traffic import traffic_scenario

    logics = [x.strip() for x in logic.split(",") if x.strip()]
    try:
        dens = [float(x) for x in densities.split(",") if x.strip()]
        if not dens or not all(0 < d < math.inf for d in dens):
            raise ValueError(f"--densities must be positive numbers, got {densities!r}")
        if not logics:
            raise ValueError("--logic: give at least one logic")
        if surveillance_range_nm is not None and not (0 < surveillance_range_nm < math.inf):
            raise ValueError("--surveillance-range-nm must be a positive number")
        from bus_schemas.vocabulary import delay_value

        dl = delay_value(delay)
        common = dict(radius_nm=radius_nm, duration_s=duration, equipped_share=equipped_share, delay=dl,
                      sensor_errors=sensor_errors, surveillance_range_nm=surveillance_range_nm)
        runs = tr.runs_for(logics, dens, seeds, **common)
        for r in {r.logic: r for r in runs}.values():
            traffic_scenario(r.spec())  # every logic and setting checked before anything runs
    except (ValueError, ScenarioError) as err:
        _fail(str(err))
    if emit is not None:
        sc, drawn = traffic_scenario(runs[0].spec())
        emit.parent.mkdir(parents=True, exist_ok=True)
        emit.write_text(dump_toml(sc))
        typer.echo(f"written: {emit} ({drawn['flights']} flights, {drawn['left_out']} left out)")
        return
    t0 = time.perf_counter()
    if only_done:
        from daa.sweep import RUNS_FILE

        done = tr.recorded(out / RUNS_FILE)
        if not done:
            _fail(f"--only-done: no traffic run in {out / RUNS_FILE}")
        dens = sorted({r.density for r, _ in done})
        logics = list(dict.fromkeys(r.logic for r, _ in done if r.logic != "none"))
        common = {k: v for k, v in vars(done[0][0]).items() if k in common}
        seeds = 1 + max(r.seed for r, _ in done)
        codes = sorted({rec["key"].split("code=")[1].split("|")[0] for _, rec in done})
    else:
        try:
            done = tr.finished(runs, tr.run_experiment(runs, out, workers, scheduler))
        except SweepError as err:
            typer.echo(f"error: {err}", err=True)
            raise typer.Exit(1)
        codes = sorted({rec["key"].split("code=")[1].split("|")[0] for _, rec in done})
    rows = tr.aggregate(done)
    settings = {"densities": dens, "seeds": f"0-{seeds - 1}", "logics": logics, **common,
                "workers": workers, "scheduler": scheduler or "LocalCluster",
                "wall_s": None if only_done else time.perf_counter() - t0,
                "run_wall_s_sum": sum(rec["wall_s"] for _, rec in done), "code_fingerprints": codes,
                "provenance": provenance()}
    md = tr.write_outputs(rows, out, settings)
    typer.echo(md)
    typer.echo(f"\nwritten: {out}/traffic.md, traffic.json, traffic.png" + ("" if only_done else ", runs.jsonl"))
    degraded = [rec["key"] for _, rec in done if rec["status"] != "ok"]
    if degraded:
        typer.echo(f"warning: {len(degraded)} degraded run(s) (reasons in runs.jsonl): {degraded[0]}", err=True)
        raise typer.Exit(EXIT_DEGRADED)


@app.command("logics")
def logics_cmd(
    settings_of: Optional[str] = typer.Option(None, "--settings", metavar="NAME",
                                              help="list the settings of this logic or preset: name, type, default"),
) -> None:
    """List the installed logics (built in, and those packages add through the entry-point group
    daa.logics) and the presets; with --settings NAME, that logic's settings and defaults."""
    from bus_schemas import logics as lg

    if settings_of is not None:
        try:
            p = lg.preset(settings_of)
            spec = lg.logic_spec(p.logic)
        except lg.LogicError as err:
            _fail(str(err))
        typer.echo(f"{p.name}: logic {spec.name} ({spec.source}), policy {p.resolved_policy()}"
                   + (f"; preset settings {p.settings}" if p.settings else ""))
        resolved = p.resolved_settings().model_dump(mode="json")
        for name, f in spec.settings.model_fields.items():
            ann = getattr(f.annotation, "__name__", None) if isinstance(f.annotation, type) else None
            ann = ann or str(f.annotation).replace("typing.", "")
            bounds = " ".join(str(m) for m in f.metadata)
            typer.echo(f"  {name:<20} {ann:<34} {resolved.get(name, '(its own)')!s:<10} {bounds}")
        return
    typer.echo("logics (name, policy, source: what it is):")
    for name in lg.logic_names():
        spec = lg.logic_spec(name)
        typer.echo(f"  {name:<12} {spec.policy:<8} {spec.source}: {spec.summary}")
    _, broken = lg._registry()
    for name, why in broken.items():
        typer.echo(f"  {name:<12} unusable: {why}")
    typer.echo("presets (--logic NAME; files in bus_schemas/presets):")
    for name in lg.preset_names():
        p = lg.preset(name)
        typer.echo(f"  {name:<12} logic {p.logic}, policy {p.resolved_policy()}"
                   + (f", {p.settings}" if p.settings else "") + (f": {p.description}" if p.description else ""))


@app.command()
def figures(
    out: Path = typer.Option(Path("results/figures"), help="output folder (PNG files, and runs.jsonl of the runs made)"),
    results: Optional[Path] = typer.Option(None, help="a `daa table` output folder: its runs time the MPC per "
                                           "encounter, and its runs with trajectories are reused"),
    configs: str = typer.Option("default", help="default (paper figs 4-5) | paper (figs 4-10) | all (32) | ids "
                                "like auto-nosens-partial-120,slow-sens-all-140"),
    logic: str = typer.Option("mpc,acasxu", help="comma-separated logics of the trajectory panels"),
    policy_figure: bool = typer.Option(True, "--policy-figure/--no-policy-figure", metavar="",
                                       help="π_common vs π_delay (paper fig. 3; 8 runs of mpc-paper, the slowest part)"),
    seed: int = typer.Option(0, help="seed of the runs drawn (matters for stochastic configurations)"),
    workers: int = typer.Option(2, min=1, help="worker processes of the embedded Dask LocalCluster"),
    scheduler: Optional[str] = typer.Option(None, help="tcp://host:8786: run on this Dask cluster instead"),
) -> None:
    """Write the paper's figures (PNG): trajectory panels per configuration (2x2 geometries), π_common
    vs π_delay, separation against time, MPC computation time per encounter.

    The encounters drawn are re-run (one seed each, with trajectories) in parallel through the same
    Dask sweep as `daa table`, cached in OUT/runs.jsonl: a rerun only redraws, an interrupted one
    resumes. Runs with trajectories in --results (`daa table --trajectories`) are reused. The
    defaults make 24 runs (8 mpc, 8 mpc-paper, 8 acasxu): about 5 minutes on 2 idle cores;
    --no-policy-figure halves that.
    """
    from daa.figures import configs_named, make_figures
    from daa.sweep import SweepError

    logics = [s.strip() for s in logic.split(",") if s.strip()]
    try:
        cfgs = configs_named(configs)
        if results is not None and not (results / "runs.jsonl").is_file():
            _fail(f"--results: no runs.jsonl in {results}")
        paths = make_figures(out, results, cfgs, logics, seed, policy_figure, workers, scheduler,
                             echo=lambda m: typer.echo(m, err=True))
    except ValueError as err:
        _fail(str(err))
    except SweepError as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(1)
    for p in paths:
        typer.echo(f"figure: {p}")


@app.command("bound")
def bound_cmd(
    scenario: Optional[Path] = typer.Option(None, "--scenario", "-s", help="a two-aircraft TOML scenario "
                                            "(instead of the paper grid)"),
    encounters: Optional[str] = typer.Option(None, help="TRACK/SPEED pairs, e.g. 90/120,180/140 (default: the 8)"),
    any_geometry: bool = typer.Option(False, "--any-geometry", metavar="",
                                      help="accept --encounters off the paper's grid"),
    equipage: str = typer.Option("partial,all", help="comma-separated: partial (AC2 manoeuvres) | all (both)"),
    out: Path = typer.Option(Path("results/bound"), help="output folder (bounds.jsonl, bounds.md)"),
    results: Optional[Path] = typer.Option(None, help="a `daa table` output folder: each logic's AFD over the "
                                           "bound, per encounter and row, into OUT/ratios.md"),
) -> None:
    """The full-information bound: the least AFD any logic could achieve in an encounter.

    The manoeuvring aircraft's turn rates over the whole run are chosen at t = 0 with perfect
    knowledge and no delay, within 2 deg/s, keeping rho = 1.8 NM at and between samples; both
    passing sides are solved (CasADi/IPOPT). Bounds are appended to OUT/bounds.jsonl as found and
    reused on a rerun. Exit code 1 if any encounter has no bound.
    """
    from daa import bound as bd
    from daa import table as tb
    from bus_schemas.vocabulary import EQUIPAGES
    from world.grid import AC2_SPEEDS_KT, RELATIVE_TRACKS_DEG, paper_encounter
    from world.scenario import ScenarioError, load_scenario

    if scenario is not None:
        try:
            scs = [load_scenario(scenario)]
        except ScenarioError as err:
            _fail(str(err))
    else:
        eqs = [e.strip() for e in equipage.split(",") if e.strip()]
        if not eqs or any(e not in EQUIPAGES for e in eqs):
            _fail(f"--equipage: expected partial, all or both, got {equipage!r}")
        try:
            enc = tb.encounters_named(encounters, any_geometry)
        except ValueError as err:
            _fail(str(err))
        scs = [paper_encounter(h, v, e) for e in eqs
               for (h, v) in (enc or [(h, v) for h in RELATIVE_TRACKS_DEG for v in AC2_SPEEDS_KT])]
    recs = bd.compute_bounds(scs, out, echo=lambda m: typer.echo(m, err=True))
    text = bd.bounds_markdown(list(recs.values()))
    if results is not None:
        if not (results / "runs.jsonl").is_file():
            _fail(f"--results: no runs.jsonl in {results}")
        from daa.sweep import load_done

        runs = list(load_done(results / "runs.jsonl").values())
        ratios = bd.ratio_tables(runs, recs)
        (out / "ratios.md").write_text(ratios + "\n")
        text += "\n\n" + ratios
    (out / "bounds.md").write_text(bd.bounds_markdown(list(recs.values())) + "\n")
    (out / "bounds.json").write_text(json.dumps(list(recs.values()), indent=1) + "\n")
    typer.echo(text)
    failed = [k for k, r in recs.items() if "error" in r]
    if failed:
        typer.echo(f"error: no bound for {', '.join(failed)}", err=True)
        raise typer.Exit(1)


@app.command("keys")
def keys_cmd(
    folder: Path = typer.Argument(..., help="folder to write the credentials into (created; files replaced)"),
    aircraft: Optional[str] = typer.Option(None, help="aircraft ids, e.g. 1,2 or 1-6 (default: those of --scenario)"),
    scenario: Optional[Path] = typer.Option(None, "--scenario", "-s", help="take the aircraft ids from this file"),
    host: list[str] = typer.Option(["localhost", "127.0.0.1"], "--host",
                                   help="name or address agents use to reach the world, repeatable"),
    sitl: Optional[str] = typer.Option(None, help="aircraft whose daa-sitl --world process needs credentials "
                                                  "(sitl-N), e.g. 2 (default: the SITL aircraft of --scenario)"),
) -> None:
    """Create a run's credentials for `daa-world --secure DIR` / `daa-agent --secure DIR`: a CA, and a
    key and certificate for the world and for each aircraft (mTLS; the world's access control admits
    aircraft N only on its own keys). Give each agent host only ca.pem and its aircraft-N files."""
    from bus_schemas.security import make_credentials

    ids: list[int] = []
    sitl_ids: list[int] = []
    if scenario is not None:
        from world.scenario import ScenarioError, load_scenario

        try:
            sc = load_scenario(scenario)
        except ScenarioError as err:
            _fail(str(err))
        ids += [a.id for a in sc.aircraft]
        if sitl is None:
            sitl_ids += [a.id for a in sc.aircraft if a.dynamics == "sitl"]

    def id_list(option: str, text: str | None) -> list[int]:
        out = []
        for tok in (t.strip() for t in (text or "").split(",") if t.strip()):
            try:
                lo, _, hi = tok.partition("-")
                out += list(range(int(lo), int(hi or lo) + 1))
            except ValueError:
                _fail(f"{option}: expected ids such as 1,2 or 1-6, got {tok!r}")
        return out

    ids += id_list("--aircraft", aircraft)
    sitl_ids += id_list("--sitl", sitl)
    if not ids:
        _fail("give the aircraft: --aircraft 1,2 or --scenario FILE")
    try:
        written = make_credentials(folder, ids, host, sitl_ids)
    except ValueError as err:
        _fail(str(err))
    typer.echo(f"wrote {len(written)} files to {folder}: ca, world, " + ", ".join(f"aircraft-{i}" for i in sorted(set(ids)))
               + "".join(f", sitl-{i}" for i in sorted(set(sitl_ids)))
               + ", and a MAVLink signing key per aircraft (mavlink-N.key)")
    typer.echo(f"world:  daa-world --secure {folder} ...   agent N:  daa-agent --id N --secure DIR --connect tls/HOST:7447")


def _row_panels(specs, out: Path) -> None:
    from daa.plots import trajectory_panels
    from daa.runner import run_inprocess

    groups = {}
    for s in specs:
        if s.seed == 0:
            groups.setdefault((s.logic, s.delay, s.sensor_errors, s.equipage, s.speed_kt), []).append(s)
    for (lg, d, sens, eq, v), ss in groups.items():
        res = [run_inprocess(s.scenario()) for s in ss]
        name = f"panels_{lg}_{d}_{'sens' if sens else 'nosens'}_{eq}_{int(v)}kt.png"
        trajectory_panels(res, [f"{int(s.rel_track)} deg, {int(v)} kt: HMD {r.metrics.hmd_m:.0f} m, AFD "
                                f"{r.metrics.afd_m:.0f} m" for s, r in zip(ss, res)], out / name,
                          f"{lg}, delay {d}, {eq} equipage")
        typer.echo(f"figure: {out / name}")


@app.command()
def review(
    paths: list[Path] = typer.Argument(..., help=".rrd file(s); several files of one run open as one recording"),
) -> None:
    """Open a run's Rerun recording in the viewer (needs a screen; exit code 2 without one)."""
    from daa.recording import has_screen, headless_hint, open_viewer

    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        _fail(f"no such recording: {', '.join(missing)}")
    if not has_screen():
        _fail(headless_hint(paths))
    try:
        code = open_viewer(paths)
    except OSError as err:
        _fail(f"cannot start the Rerun viewer: {err}")
    raise typer.Exit(code)


@app.command("merge-recordings")
def merge_recordings_cmd(
    out: Path = typer.Argument(..., help="the merged .rrd to write"),
    inputs: list[Path] = typer.Argument(..., help="the .rrd files of one run (world's and agents')"),
) -> None:
    """Merge the .rrd files of a distributed run (same recording id) into one, with `rerun rrd merge`."""
    from daa.recording import merge_recordings

    missing = [str(p) for p in inputs if not p.is_file()]
    if missing:
        _fail(f"no such recording: {', '.join(missing)}")
    proc = merge_recordings(out, inputs)
    if proc.returncode != 0:
        typer.echo(proc.stderr.strip()[-2000:], err=True)
        _fail(f"rerun rrd merge failed (exit code {proc.returncode})")
    typer.echo(f"merged {len(inputs)} file(s) into {out}")


@app.command("report")
def report_cmd(
    check: bool = typer.Option(False, "--check", help="rewrite nothing; exit code 1 if a generated block "
                                                     "differs from what the result files give"),
) -> None:
    """Rewrite the generated blocks of the README (the headline results) from the files in
    docs/results, so that no published figure disagrees with its file."""
    from daa.report import ReportError, report

    try:
        stale = report(check=check)
    except ReportError as err:
        _fail(str(err))
    for name in stale:
        typer.echo(f"{'stale' if check else 'rewritten'}: {name}")
    if check and stale:
        raise typer.Exit(exit_codes.FAILED)
    if not stale:
        typer.echo("every generated block agrees with its result files")


EXIT_SIGINT, EXIT_SIGTERM = exit_codes.INTERRUPTED, exit_codes.TERMINATED


def main() -> None:
    import signal

    from daa.interrupt import TERMINATED, raise_terminated

    # SIGTERM stops a sweep as Ctrl-C does (cancel, close the cluster, keep every finished run):
    # a sweep started in the background has SIGINT ignored, so kill is how it is stopped
    signal.signal(signal.SIGTERM, raise_terminated)
    try:
        app()
    except KeyboardInterrupt:
        typer.echo("interrupted: finished runs are kept in runs.jsonl", err=True)
        sys.exit(EXIT_SIGTERM if TERMINATED.is_set() else EXIT_SIGINT)
    except SystemExit as done:  # typer ends an interrupted command with exit code 130 itself
        if done.code == EXIT_SIGINT and TERMINATED.is_set():
            sys.exit(EXIT_SIGTERM)
        raise


if __name__ == "__main__":
    main()
