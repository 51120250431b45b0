"""`daa`: the user's command. Runs one encounter or the paper's Table 1, in this process.

Exit codes: 0 ok, 1 a run failed, 2 bad input (scenario file, option value, missing data).
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Optional

import typer

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Intent-aware MPC detect-and-avoid vs ACAS Xu: encounters, Table 1, figures.")

EXIT_BAD_INPUT = 2


def _fail(message: str) -> None:
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(EXIT_BAD_INPUT)


def _delay_value(delay: str):
    if delay in ("auto", "quick", "slow", "stoch"):
        return delay
    try:
        v = float(delay)
    except ValueError:
        _fail(f"--delay must be auto, quick, slow, stoch or seconds, got {delay!r}")
    if not (v >= 0.0) or v != v or v == float("inf"):
        _fail(f"--delay in seconds must be finite and >= 0, got {delay!r}")
    return v


def _metrics_line(m) -> str:
    return (f"LDWC {'yes' if m.ldwc else 'no'}  NMAC {'yes' if m.nmac else 'no'}  "
            f"HMD {m.hmd_m:.0f} m  AFD {m.afd_m:.0f} m")


@app.command()
def run(
    scenario: Optional[Path] = typer.Option(None, "--scenario", "-s", help="TOML scenario file (overrides the grid options)"),
    track: float = typer.Option(90.0, help="AC2 relative track, deg (paper grid: 45, 90, 135, 180)"),
    speed: float = typer.Option(120.0, help="AC2 speed, kt (paper grid: 120 or 140)"),
    delay: str = typer.Option("auto", help="auto (1 s) | quick (4 s) | slow (12 s) | stoch | seconds"),
    equipage: str = typer.Option("partial", help="partial (only AC2 equipped) | all"),
    logic: str = typer.Option("mpc", help="mpc | mpc-paper | acasxu"),
    policy: Optional[str] = typer.Option(None, help="common | delay | predict (default: the logic's own)"),
    sensor_errors: bool = typer.Option(False, "--sensor-errors", help="AR(1) surveillance errors"),
    seed: int = typer.Option(0, help="seed of every random draw (recorded with the results)"),
    plot: Optional[Path] = typer.Option(None, help="write the run's figure (PNG) to this file"),
    out: Optional[Path] = typer.Option(None, help="write the run's results (JSON) to this file"),
) -> None:
    """Run one encounter and print its metrics."""
    from daa.runner import run_inprocess
    from daa.table import LOGICS
    from world.grid import paper_encounter
    from world.scenario import ScenarioError, load_scenario

    if scenario is not None:
        try:
            sc = load_scenario(scenario)
        except ScenarioError as err:
            _fail(str(err))
    else:
        if logic not in LOGICS:
            _fail(f"--logic must be one of {', '.join(LOGICS)}, got {logic!r}")
        if equipage not in ("partial", "all"):
            _fail(f"--equipage must be partial or all, got {equipage!r}")
        lg, variant, pol = LOGICS[logic]
        if policy is not None and policy not in ("common", "delay", "predict"):
            _fail(f"--policy must be common, delay or predict, got {policy!r}")
        try:
            sc = paper_encounter(track, speed, equipage, delay=_delay_value(delay), sensor_errors=sensor_errors,
                                 seed=seed, logic=lg, variant=variant, policy=policy or pol)
        except ScenarioError as err:
            _fail(str(err))
    t0 = time.perf_counter()
    res = run_inprocess(sc)
    wall = time.perf_counter() - t0
    typer.echo(f"{sc.name}  logic={sc.logic}/{sc.variant}  policy={sc.policy}  delay={sc.delay}  seed={sc.seed}")
    typer.echo(_metrics_line(res.metrics) + f"  ({wall:.1f} s wall)")
    summary = res.summary()
    summary["settings"] = res.scenario
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(summary, indent=1))
        typer.echo(f"results: {out}")
    if plot is not None:
        from daa.plots import run_figure

        plot.parent.mkdir(parents=True, exist_ok=True)
        run_figure(res, plot, f"{sc.name}  {sc.logic}/{sc.variant}/{sc.policy}  delay {sc.delay}  —  "
                   + _metrics_line(res.metrics))
        typer.echo(f"figure: {plot}")


@app.command()
def table(
    rows: str = typer.Option("deterministic", help="deterministic (6 rows) | all (16 rows)"),
    logic: str = typer.Option("mpc", help="comma-separated: mpc, mpc-paper, acasxu"),
    out: Path = typer.Option(Path("results/table"), help="output folder (runs.jsonl, table.md/.csv/.json)"),
    workers: int = typer.Option(2, min=1, help="parallel processes"),
    plot: bool = typer.Option(False, "--plot", help="also write the 2x2 trajectory panels per row"),
) -> None:
    """Run the paper's Table 1 rows; print Markdown beside the paper's figures; write CSV/JSON."""
    from daa import table as tb

    logics = [s.strip() for s in logic.split(",") if s.strip()]
    bad = [lg for lg in logics if lg not in tb.LOGICS]
    if bad or not logics:
        _fail(f"--logic: unknown {bad or logic!r}; choose from {', '.join(tb.LOGICS)}")
    try:
        row_keys = tb.rows_named(rows)
    except ValueError as err:
        _fail(str(err))
    specs = tb.specs_for(row_keys, logics)
    t0 = time.perf_counter()
    last = [0]

    def progress(done, total):
        if done != last[0] or done == 0:
            typer.echo(f"  runs {done}/{total}  ({time.perf_counter() - t0:.0f} s)", err=True)
            last[0] = done

    recs = tb.run_specs(specs, out, workers, progress)
    rows_out = tb.aggregate(specs, recs)
    settings = {"rows": rows, "logics": {lg: tb.LOGICS[lg] for lg in logics}, "workers": workers,
                "grid": "paper §IV: AC2 relative track 45/90/135/180 deg x 120/140 kt, planned CPA at 300 s",
                "seeds": "deterministic rows: seed 0; stochastic rows: seeds 0-9", "wall_s": time.perf_counter() - t0}
    md = tb.write_outputs(rows_out, recs, logics, out, settings)
    typer.echo(md)
    typer.echo(f"\nwritten: {out}/table.md, table.csv, table.json, runs.jsonl")
    if plot:
        _row_panels(specs, out)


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


def main() -> None:
    try:
        app()
    except KeyboardInterrupt:
        typer.echo("interrupted: finished runs are kept in runs.jsonl", err=True)
        sys.exit(130)


if __name__ == "__main__":
    main()
