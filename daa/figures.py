"""`daa figures`: the paper's figures from one command.

Figures (PNG, in OUT):
- ``panels_<logic>_<config>.png``: per configuration (delay, sensor errors, equipage, AC2 speed) the
  four geometries 45/90/135/180 deg as 2x2 trajectory panels (paper figures 4-10);
- ``policies_mpc-paper_slow-nosens-all-120.png``: π_common (dashed) against π_delay (solid), both
  aircraft equipped, slow delay, same speeds, the MPC of eq. (2) (paper figure 3);
- ``separation_<logic>.png``: separation against time over all the encounters drawn, with the
  minimum, the mean and ρ (paper figure 11);
- ``solve_time.png``: MPC computation time per encounter (paper's computation-time figure).

How: the trajectories are not in a table's runs.jsonl (unless `daa table --trajectories` stored
them), so the encounters drawn are re-run in parallel through the same Dask sweep as `daa table`,
one seed each, with their trajectories, into OUT/runs.jsonl: an interrupted `daa figures` resumes,
and a rerun only redraws. Runs with trajectories found in ``--results DIR/runs.jsonl`` are reused,
not re-run. The computation-time chart uses every MPC run in ``--results`` when given (e.g. a whole
Table 1 sweep), else the MPC runs made here.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bus_schemas.vocabulary import POLICIES
from daa.paper_table import ROWS_ALL
from daa.sweep import RUNS_FILE, load_done, run_sweep
from bus_schemas.logics import LogicError, preset
from daa.table import RunSpec, mpc_solver, row_id, run_one
from world.grid import RELATIVE_TRACKS_DEG

# (delay, sensor errors, equipage, AC2 speed kt): the configurations of the paper's figures 4-10
PAPER_FIGURES = [("auto", False, "partial", 120.0), ("slow", False, "partial", 140.0), ("auto", False, "all", 120.0),
                 ("quick", False, "all", 140.0), ("quick", True, "partial", 140.0), ("slow", True, "all", 120.0),
                 ("stoch", True, "partial", 120.0)]
DEFAULT_CONFIGS = PAPER_FIGURES[:2]  # figures 4 and 5: both speeds, so all 8 encounters are timed
POLICY_CONFIG = ("slow", False, "all", 120.0)  # paper figure 3
MPC_LOGICS = ("mpc", "mpc-paper")


def config_id(cfg) -> str:
    d, s, e, v = cfg
    return f"{row_id((d, s, e))}-{int(v)}"


def configs_named(text: str):
    """default | paper | all | comma-separated ids like ``auto-nosens-partial-120``."""
    if text == "default":
        return list(DEFAULT_CONFIGS)
    if text == "paper":
        return list(PAPER_FIGURES)
    every = [(d, s, e, v) for (d, s, e) in ROWS_ALL for v in (120.0, 140.0)]
    if text == "all":
        return every
    ids = {config_id(c): c for c in every}
    wanted = [t.strip() for t in text.split(",") if t.strip()]
    bad = [t for t in wanted if t not in ids]
    if bad or not wanted:
        raise ValueError(f"--configs must be default, paper, all or ids like auto-nosens-partial-120 "
                         f"(delay-sens|nosens-partial|all-120|140), got {text!r}")
    return [ids[t] for t in wanted]


@dataclass
class TrajView:
    """A run read back from runs.jsonl, with what the plots need."""

    rec: dict
    times: np.ndarray
    states: dict[int, np.ndarray]
    planned: dict[int, np.ndarray]

    @classmethod
    def of(cls, rec: dict) -> "TrajView":
        tr = rec["traj"]
        states = {int(i): np.asarray(v, dtype=float) for i, v in tr["states"].items()}
        planned = {int(i): np.asarray(v, dtype=float) for i, v in tr["planned"].items()}
        n = len(next(iter(states.values())))
        return cls(rec, np.arange(n) * float(tr.get("dt", 1.0)), states, planned)

    @property
    def label(self) -> str:
        sp = self.rec["spec"]
        return (f"{int(sp['rel_track'])} deg, {int(sp['speed_kt'])} kt: HMD {self.rec['hmd_m']:.0f} m, "
                f"AFD {self.rec['afd_m']:.0f} m")


def figure_specs(configs, logics, seed: int = 0, policy_figure: bool = True) -> dict[str, list[RunSpec]]:
    """The runs each figure needs: ``{"panels|<logic>|<config id>": [4 specs], "policy|common": ...}``."""
    out: dict[str, list[RunSpec]] = {}
    for lg in logics:
        for (d, s, e, v) in configs:
            out[f"panels|{lg}|{config_id((d, s, e, v))}"] = [RunSpec(lg, d, s, e, h, v, seed, solver=mpc_solver(lg, None))
                                                              for h in RELATIVE_TRACKS_DEG]
    if policy_figure:
        d, s, e, v = POLICY_CONFIG
        for pol in [p for p in POLICIES if p != "predict"]:  # the paper's two (fig. 3), not ours
            out[f"policy|{pol}"] = [RunSpec("mpc-paper", d, s, e, h, v, seed, policy=pol,
                                                 solver=mpc_solver("mpc-paper", None)) for h in RELATIVE_TRACKS_DEG]
    return out


def _equipped(rec: dict) -> set[str]:
    ac = (rec.get("settings") or {}).get("aircraft")
    if ac:
        return {str(a["id"]) for a in ac if a.get("equipped", True)}
    return {"1", "2"} if rec.get("spec", {}).get("equipage") == "all" else {"2"}  # the paper grid


def solve_time_groups(recs) -> tuple[dict[str, dict[str, list[float]]], float | None]:
    """Per MPC logic (with its policy when not its own) and encounter: each equipped aircraft's total
    solve time over its run (s); and the simulated time of those runs (None if they differ)."""
    groups: dict[str, dict[str, list[float]]] = {}
    durations = set()
    for r in recs:
        sp = r.get("spec", {})
        if sp.get("logic") not in MPC_LOGICS:
            continue
        name = sp["logic"] + (f" ({sp['policy']})" if sp.get("policy") else "")
        enc = f"{int(sp['rel_track'])} deg, {int(sp['speed_kt'])} kt"
        for ac, st in r.get("solve_time_s", {}).items():
            if st.get("n") and ac in _equipped(r):  # an unequipped aircraft "solves" nothing, in no time
                groups.setdefault(name, {}).setdefault(enc, []).append(float(st["total"]))
        dur = (r.get("settings") or {}).get("duration_s") or sp.get("duration") or 600.0
        durations.add(float(dur))
    return groups, (durations.pop() if len(durations) == 1 else None)


def make_figures(out: Path, results: Path | None = None, configs=None, logics=("mpc", "acasxu"), seed: int = 0,
                 policy_figure: bool = True, workers: int = 2, scheduler: str | None = None,
                 progress=True, echo=print) -> list[Path]:
    from daa import plots

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    configs = list(DEFAULT_CONFIGS if configs is None else configs)
    for lg in logics:
        try:
            preset(lg)
        except LogicError as err:
            raise ValueError(str(err)) from None
    need = figure_specs(configs, logics, seed, policy_figure)
    specs = list({s.key: s for ss in need.values() for s in ss}.values())

    prior = load_done(Path(results) / RUNS_FILE) if results else {}
    have = {k: r for k, r in prior.items() if "traj" in r}
    todo = [s for s in specs if s.key not in have]
    recs = dict(have)
    if todo:
        recs.update(run_sweep(todo, out / RUNS_FILE, functools.partial(run_one, trajectory=True), workers=workers,
                              scheduler=scheduler, progress=progress, description="figures"))
    echo(f"runs: {len(specs)} needed, {len(specs) - len(todo)} reused from {results}/{RUNS_FILE}"
         if results else f"runs: {len(specs)} (cached in {out / RUNS_FILE})")

    written: list[Path] = []
    views = {k: TrajView.of(r) for k, r in recs.items() if k in {s.key for s in specs}}
    by_logic: dict[str, list[TrajView]] = {}
    for name, ss in need.items():
        kind, *rest = name.split("|")
        if kind != "panels":
            continue
        lg, cid = rest
        vs = [views[s.key] for s in ss]
        by_logic.setdefault(lg, []).extend(vs)
        d, sens, e, v = ss[0].delay, ss[0].sensor_errors, ss[0].equipage, ss[0].speed_kt
        stoch = f", seed {seed}" if (d == "stoch" or sens) else ""
        written.append(plots.trajectory_panels(
            vs, [x.label for x in vs], out / f"panels_{lg}_{cid}.png",
            f"{lg}: delay {d}, sensor errors {'yes' if sens else 'no'}, {e} equipage, AC2 {int(v)} kt{stoch}"))
    if policy_figure:
        common = [views[s.key] for s in need["policy|common"]]
        delay = [views[s.key] for s in need["policy|delay"]]
        titles = [f"{int(h)} deg: HMD {a.rec['hmd_m']:.0f} / {b.rec['hmd_m']:.0f} m, AFD {a.rec['afd_m']:.0f} / "
                  f"{b.rec['afd_m']:.0f} m" for h, a, b in zip(RELATIVE_TRACKS_DEG, common, delay)]
        written.append(plots.policy_panels(
            common, delay, titles, out / f"policies_mpc-paper_{config_id(POLICY_CONFIG)}.png",
            "MPC of eq. (2): π_common (dashed) vs π_delay (solid); both equipped, slow delay, 120 kt "
            "(titles: common / delay)"))
    for lg, vs in by_logic.items():
        written.append(plots.separation_plot(
            vs, [x.label.split(":")[0] for x in vs], out / f"separation_{lg}.png",
            f"{lg}: horizontal separation over {len(vs)} encounters ({', '.join(config_id(c) for c in configs)})"))
    source = list(prior.values()) if prior else [recs[s.key] for s in specs]
    groups, simulated = solve_time_groups(source)
    if groups:
        written.append(plots.solve_time_bars(
            groups, out / "solve_time.png", simulated,
            f"MPC computation time per aircraft and encounter, from {'the runs in ' + str(results) if prior else 'these runs'}"))
    else:
        echo("solve_time.png: not written, no MPC runs to time (add mpc to --logic, or give --results with MPC runs)")
    return written
