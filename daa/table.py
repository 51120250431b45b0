"""Table 1: run the paper's encounter grid per row and logic, aggregate, write Markdown/CSV/LaTeX/JSON.

The runs go through the Dask sweep (``daa.sweep``): each finished run is appended to ``runs.jsonl``
at once (with its key, seed and settings), so an interrupted table keeps what it computed and a
rerun skips the runs already there.
"""
from __future__ import annotations

import csv
import functools
import hashlib
import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from bus_schemas.logics import Preset, choose, logic_spec, preset, validate_settings
from daa.paper_table import PAPER, ROWS_ALL, ROWS_DETERMINISTIC
from daa.sweep import RUNS_FILE, load_done, run_sweep  # noqa: F401  (load_done: kept importable here)
from world.grid import AC2_SPEEDS_KT, DURATION_S, RELATIVE_TRACKS_DEG, T_CPA_S, paper_encounter
from world.metrics import RunMetrics, aggregate_row
from world.provenance import code_fingerprint, machine, networks_fingerprint
from world.streams import STREAM_SCHEME



def table_logic(label: str, config: str | None = None) -> Preset:
    """The preset a table column flies: a user's logic configuration (``config``, its JSON as
    carried by a RunSpec) or the preset or logic named ``label`` (``bus_schemas.logics.preset``)."""
    if config is not None:
        return Preset.model_validate_json(config)
    return preset(label)


def user_logic(path: str) -> tuple[str, str]:
    """A ``--logic-config FILE`` as a table column: its label and the JSON a RunSpec carries."""
    p = choose(path)
    return p.name, p.model_dump_json()


@dataclass(frozen=True)
class RunSpec:
    logic: str
    delay: str
    sensor_errors: bool
    equipage: str
    rel_track: float
    speed_kt: float
    seed: int
    policy: str | None = None  # None: the preset's delay policy (bus_schemas/presets, table_logic)
    t_cpa: float | None = None  # None: the paper grid's T_CPA_S (300 s)
    duration: float | None = None  # None: the paper grid's DURATION_S (600 s)
    solver: str | None = None  # MPC solver (sqp | ipopt); specs_for sets the variant's default
    horizon: int | None = None  # MPC horizon N in steps; None: the paper's 120
    dynamics: str | None = None  # None: the unicycle; "sitl": equipped aircraft fly daa-sitl (JSBSim + MAVLink)
    config: str | None = None  # a user's logic configuration (Preset JSON; --logic-config); None: preset(logic)

    @property
    def preset(self) -> Preset:
        return table_logic(self.logic, self.config)

    @property
    def stochastic(self) -> bool:
        return self.delay == "stoch" or self.sensor_errors

    @property
    def key(self) -> str:
        k = (f"{self.logic}|{self.delay}|{'sens' if self.sensor_errors else 'nosens'}|{self.equipage}|"
             f"{int(self.rel_track)}|{int(self.speed_kt)}|{self.seed}")
        if self.stochastic:  # a run drawn under an earlier stream scheme is a different run
            k += f"|streams={STREAM_SCHEME}"
        # the optional fields join the key only when set
        for name in ("policy", "t_cpa", "duration", "solver", "horizon", "dynamics"):
            v = getattr(self, name)
            if v is not None:
                k += f"|{name}={v:g}" if isinstance(v, float) else f"|{name}={v}"
        if self.config is not None:  # a user's configuration: the runs of another one are other runs
            k += f"|config={hashlib.sha256(self.config.encode()).hexdigest()[:12]}"
        # What else determines the result: the code, for ACAS Xu the network set, and a logic of
        # another package its version. A table resumed after any changed computes its runs again.
        k += f"|code={code_fingerprint()}"
        spec = logic_spec(self.preset.logic)
        if spec.name == "acasxu":
            k += f"|nets={networks_fingerprint()}"
        if spec.source != "built-in":
            k += f"|package={spec.source}"
        return k

    def logic_settings(self) -> dict:
        """The preset's settings with this run's --solver / --horizon."""
        extra = {k: v for k, v in (("solver", self.solver), ("horizon", self.horizon)) if v is not None}
        return {**self.preset.settings, **extra}

    def scenario(self):
        p = self.preset
        return paper_encounter(self.rel_track, self.speed_kt, self.equipage, delay=self.delay,
                               sensor_errors=self.sensor_errors, seed=self.seed, logic=p.logic,
                               policy=self.policy or p.resolved_policy(),
                               t_cpa=T_CPA_S if self.t_cpa is None else self.t_cpa,
                               duration=DURATION_S if self.duration is None else self.duration,
                               logic_settings=self.logic_settings(), dynamics=self.dynamics)


def is_mpc(label: str, config: str | None = None) -> bool:
    return table_logic(label, config).logic == "mpc"


def mpc_solver(label: str, solver: str | None, config: str | None = None) -> str | None:
    """The solver a table logic runs with: the given one, else its settings' (the variant's default:
    the fast SQP path for ``mpc``, IPOPT for ``mpc-paper``); None for a logic without an MPC. A
    ValueError names a solver the logic's settings refuse."""
    p = table_logic(label, config)
    if p.logic != "mpc":
        return None
    return validate_settings("mpc", {**p.settings, **({} if solver is None else {"solver": solver})}).solver


def specs_for(rows, logics, seeds_stochastic: int = 10, encounters=None, t_cpa: float | None = None,
              duration: float | None = None, solver: str | None = None, horizon: int | None = None,
              dynamics: str | None = None, configs: dict[str, str] | None = None) -> list[RunSpec]:
    """The runs of the given rows and logics: each encounter once (seed 0) in a deterministic row,
    ``seeds_stochastic`` times (seeds 0..n-1) in a row with a stochastic delay or sensor errors.
    ``encounters``: (relative track, AC2 speed) pairs, default the paper's 8. ``configs``: the
    user's logic configurations among ``logics``, label -> Preset JSON (``user_logic``)."""
    configs = configs or {}
    encounters = list(encounters) if encounters else [(h, v) for h in RELATIVE_TRACKS_DEG for v in AC2_SPEEDS_KT]
    out = []
    for (delay, sens, eq) in rows:
        stochastic = delay == "stoch" or sens
        seeds = range(seeds_stochastic) if stochastic else [0]
        for lg in logics:
            for h, v in encounters:
                for s in seeds:
                    cf = configs.get(lg)
                    mpc = is_mpc(lg, cf)
                    out.append(RunSpec(lg, delay, sens, eq, float(h), float(v), s, t_cpa=t_cpa, duration=duration,
                                       solver=mpc_solver(lg, solver, cf), horizon=horizon if mpc else None,
                                       dynamics=dynamics, config=cf))
    return out


def _round_xy(a) -> list:
    return [[round(float(x), 1), round(float(y), 1)] for x, y in a[:, :2]]


def run_one(spec: RunSpec, trajectory: bool = False) -> dict:
    """One run: its key, spec, seed, settings (the whole scenario), metrics, solve-time stats and
    the machine it ran on (a sweep's workers may differ: ``world.provenance.machine``); with
    ``trajectory``, also the true and planned horizontal positions (m, 0.1 m) at every step."""
    from daa.runner import run_inprocess

    t0 = time.perf_counter()
    res = run_inprocess(spec.scenario())
    out = {"key": spec.key, "spec": asdict(spec), **res.summary(), "settings": res.scenario,
           "wall_s": time.perf_counter() - t0, "machine": machine()}
    if trajectory:
        out["traj"] = {"dt": float(res.times[1] - res.times[0]) if len(res.times) > 1 else 1.0,
                       "states": {str(i): _round_xy(st) for i, st in res.states.items()},
                       "planned": {str(i): _round_xy(pl) for i, pl in res.planned.items()}}
    return out


def run_specs(specs: list[RunSpec], out_dir: Path, workers: int = 2, progress=None, scheduler: str | None = None,
              trajectories: bool = False, description: str = "table") -> dict[str, dict]:
    """Run the specs not yet in ``out_dir/runs.jsonl`` on Dask (a LocalCluster of ``workers``
    processes, or the cluster at ``scheduler``); return every spec's record by key.
    ``progress``: True for a progress bar on stderr, or a callable ``(done, total)``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    fn = functools.partial(run_one, trajectory=True) if trajectories else run_one
    return run_sweep(specs, out_dir / RUNS_FILE, fn, workers=workers, scheduler=scheduler, progress=progress,
                     description=description)


def _metrics(rec: dict) -> RunMetrics:
    return RunMetrics(ldwc=rec["ldwc"], nmac=rec["nmac"], hmd_m=rec["hmd_m"], afd_m=rec["afd_m"],
                      first_ldwc_t=rec.get("first_ldwc_t"))


def aggregate(specs: list[RunSpec], recs: dict[str, dict], bounds: dict[str, dict] | None = None) -> list[dict]:
    """Each (row, logic): LDWC/NMAC %, HMD and AFD mean and SD, the median solve time and, with
    ``bounds`` (``daa.bound.load_bounds``), the mean over the row's runs of AFD / the encounter's bound."""
    from daa.bound import afd_ratio

    rows = []
    groups: dict[tuple, list[dict]] = {}
    for s in specs:
        groups.setdefault((s.delay, s.sensor_errors, s.equipage, s.logic), []).append(recs[s.key])
    for (delay, sens, eq, logic), rs in groups.items():
        st = aggregate_row([_metrics(r) for r in rs]).to_dict()
        rows.append({"delay": delay, "sensor_errors": sens, "equipage": eq, "logic": logic, **st,
                     "runs": len(rs), "degraded_runs": sum(1 for r in rs if r.get("status", "ok") != "ok"),
                     "solve_median_s": _median([r["solve_time_s"][k].get("median") for r in rs
                                                for k in r["solve_time_s"] if r["solve_time_s"][k].get("n")])})
        track = [v for r in rs for v in r.get("turn_rate_tracking", {}).values()]
        if track:  # aircraft flown on daa-sitl: how their course rate followed the turn rate in effect
            rows[-1]["tracking_rms_deg_s"] = sum(v["rms_deg_s"] for v in track) / len(track)
            rows[-1]["tracking_max_deg_s"] = max(v["max_deg_s"] for v in track)
        if bounds is not None:
            ratios = [afd_ratio(r, bounds) for r in rs]
            ok = [x for x in ratios if x is not None]
            rows[-1]["afd_bound_ratio_mean"] = sum(ok) / len(ok) if len(ok) == len(ratios) else None
    return rows


def _median(v):
    v = sorted(x for x in v if x is not None)
    return v[len(v) // 2] if v else None


def markdown(rows: list[dict], logics: list[str]) -> str:
    head = ["delay", "sensor", "DAA equipped"]
    for lg in logics:
        head += [f"{lg} LDWC %", f"{lg} NMAC %", f"{lg} HMD mean (SD)", f"{lg} AFD mean (SD)"]
    ratio = any(r.get("afd_bound_ratio_mean") is not None for r in rows)
    if ratio:
        head += [f"{lg} AFD / bound" for lg in logics]
    head += ["paper MPC LDWC / HMD / AFD", "paper ACAS Xu (CAVEAT) LDWC / HMD / AFD"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    keyed = {(r["delay"], r["sensor_errors"], r["equipage"], r["logic"]): r for r in rows}
    order = [k for k in ROWS_ALL if any((k[0], k[1], k[2], lg) in keyed for lg in logics)]
    for (d, s, e) in order:
        cells = [d, "yes" if s else "no", e]
        for lg in logics:
            r = keyed.get((d, s, e, lg))
            if r is None:
                cells += ["", "", "", ""]
                continue
            cells += [f"{r['ldwc_pct']:.2f}", f"{r['nmac_pct']:.2f}", f"{r['hmd_mean']:.0f} ({r['hmd_sd']:.0f})",
                      f"{r['afd_mean']:.0f} ({r['afd_sd']:.0f})"]
        if ratio:
            for lg in logics:
                v = (keyed.get((d, s, e, lg)) or {}).get("afd_bound_ratio_mean")
                cells.append("" if v is None else f"{v:.2f}")
        for ref in ("mpc_paper", "acasxu_caveat"):
            p = PAPER[(d, s, e)][ref]
            cells.append(f"{p['ldwc_pct']:.2f} / {p['hmd_mean']:.0f} / {p['afd_mean']:.0f}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_outputs(rows: list[dict], recs: dict[str, dict], logics: list[str], out_dir: Path, settings: dict) -> str:
    md = markdown(rows, logics)
    (out_dir / "table.md").write_text(md + "\n")
    (out_dir / "table.tex").write_text(latex(rows, logics, settings.get("incomplete_rows")) + "\n")
    with (out_dir / "table.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0].keys()))
        w.writeheader()
        w.writerows(rows)
    (out_dir / "table.json").write_text(json.dumps({"settings": settings, "rows": rows,
                                                     "runs": list(recs.values())}, indent=1))
    return md


def row_id(row) -> str:
    """``auto-nosens-partial`` for the row (auto, False, partial)."""
    d, s, e = row
    return f"{d}-{'sens' if s else 'nosens'}-{e}"


def rows_named(name: str):
    """deterministic (6 rows) | stochastic (10) | all (16) | comma-separated row ids such as
    ``stoch-sens-partial,auto-nosens-all`` (delay-sens|nosens-partial|all), in the paper's order."""
    if name == "deterministic":
        return ROWS_DETERMINISTIC
    if name == "all":
        return ROWS_ALL
    if name == "stochastic":
        return [r for r in ROWS_ALL if r not in ROWS_DETERMINISTIC]
    ids = {row_id(r): r for r in ROWS_ALL}
    wanted = [t.strip() for t in name.split(",") if t.strip()]
    bad = [t for t in wanted if t not in ids]
    if bad or not wanted:
        raise ValueError(f"--rows must be deterministic, stochastic, all or row ids like auto-nosens-partial "
                         f"(one of {', '.join(ids)}), got {name!r}")
    return [r for r in ROWS_ALL if row_id(r) in wanted]


def encounters_named(text: str | None, any_geometry: bool = False):
    """None or '' for the paper's 8; else comma-separated TRACK/SPEED pairs, e.g. ``90/120,180/140``,
    each on the paper's grid unless ``any_geometry`` (as ``--track`` / ``--speed`` of ``daa run``)."""
    from world.grid import check_on_grid

    if not text:
        return None
    out = []
    for tok in (t.strip() for t in text.split(",") if t.strip()):
        try:
            h, v = (float(x) for x in tok.split("/"))
        except ValueError:
            raise ValueError(f"--encounters: expected TRACK/SPEED pairs such as 90/120, got {tok!r}") from None
        if not (math.isfinite(h) and math.isfinite(v) and v > 0):
            raise ValueError(f"--encounters: track and speed must be finite, speed > 0, got {tok!r}")
        try:
            check_on_grid(h, v, any_geometry)
        except ValueError as err:
            raise ValueError(f"--encounters {tok}: {str(err).replace('--track', 'track').replace('--speed', 'speed')}") from None
        out.append((h, v))
    return out


# -- LaTeX: the paper's Table 1 layout (booktabs), ours beside the paper's figures -----------------
_COLOR = {"mpc": "blue", "mpc-paper": "teal", "acasxu": None}  # other logics: _OTHER_COLORS, in turn
_OTHER_COLORS = ("red", "violet", "orange", "brown", "olive")
_PAPER_REF = {"mpc": "mpc_paper", "mpc-paper": "mpc_paper", "acasxu": "acasxu_caveat"}  # others: the paper's MPC


def _tex_cell(lines: list[tuple[str, str | None]]) -> str:
    parts = [f"\\textcolor{{{c}}}{{{t}}}" if c else t for t, c in lines]
    return parts[0] if len(parts) == 1 else "\\makecell{" + " \\\\ ".join(parts) + "}"


def latex(rows: list[dict], logics: list[str], incomplete: dict[str, str] | None = None) -> str:
    """Table 1 as LaTeX (booktabs, makecell, xcolor): one line per scenario as in the paper, each
    figure stacked per logic (ACAS Xu black, MPC blue, as the paper colours them), ours beside the
    paper's. The paper reports the MPC of its eq. (2) and ACAS Xu as evaluated in CAVEAT.
    ``incomplete`` ("ROW-ID LOGIC" -> "k of n runs", as ``daa table --only-done`` finds them): those
    rows are marked with a dagger and listed under the table, as table.md lists them."""
    incomplete = incomplete or {}
    order_lg = sorted(logics, key=lambda lg: 0 if lg == "acasxu" else 1)  # the paper: ACAS Xu above MPC
    keyed = {(r["delay"], r["sensor_errors"], r["equipage"], r["logic"]): r for r in rows}
    order = [k for k in ROWS_ALL if any((k[0], k[1], k[2], lg) in keyed for lg in logics)]
    fields = [("ldwc_pct", "{:.2f}"), ("nmac_pct", "{:.2f}"), ("hmd_mean", "{:.0f}"), ("hmd_sd", "{:.0f}"),
              ("afd_mean", "{:.0f}"), ("afd_sd", "{:.0f}")]
    others = iter(_OTHER_COLORS * (1 + len(logics) // len(_OTHER_COLORS)))
    color = {lg: _COLOR[lg] if lg in _COLOR else next(others) for lg in order_lg}
    legend = ", ".join(f"{lg} {'black' if color[lg] is None else color[lg]}" for lg in order_lg)
    out = [
        "% Table 1: ours beside the paper's (Kordabad et al., Table 1). Needs \\usepackage{booktabs,makecell,xcolor}.",
        f"% Each cell stacks the logics: {legend}. Paper columns: its MPC (eq. 2) and ACAS Xu in CAVEAT.",
        "\\begin{table}",
        "\\centering",
        "\\caption{Statistics of the encounter scenarios: ours and the paper's "
        f"({legend}).}}",
        "\\label{tab:table1-ours}",
        "\\tiny",
        "\\setlength{\\tabcolsep}{3pt}",
        "\\begin{tabular}{llll" + "rr" * len(fields) + "}",
        "\\toprule",
        "\\multicolumn{4}{c}{Scenario} & \\multicolumn{2}{c}{LDWC (\\%)} & \\multicolumn{2}{c}{NMAC (\\%)} & "
        "\\multicolumn{2}{c}{HMD mean (m)} & \\multicolumn{2}{c}{HMD SD (m)} & \\multicolumn{2}{c}{AFD mean (m)} & "
        "\\multicolumn{2}{c}{AFD SD (m)} \\\\",
        "\\cmidrule(lr){1-4}" + "".join(f"\\cmidrule(lr){{{c}-{c + 1}}}" for c in range(5, 17, 2)),
        "Delay & Sensor errors & DAA equipped & Type" + " & ours & paper" * len(fields) + " \\\\",
        "\\midrule",
    ]
    for n, (d, s, e) in enumerate(order):
        short = any(k.split(" ")[0] == row_id((d, s, e)) for k in incomplete)
        cells = [d + ("$^\\dagger$" if short else ""), "yes" if s else "no", e,
                 "stoch." if (d == "stoch" or s) else "det."]
        for f, fmt in fields:
            ours, paper = [], []
            for lg in order_lg:
                r = keyed.get((d, s, e, lg))
                v = None if r is None else r.get(f)
                ours.append(("--" if v is None or v != v else fmt.format(v), color[lg]))
                paper.append((fmt.format(PAPER[(d, s, e)][_PAPER_REF.get(lg, "mpc_paper")][f]), color[lg]))
            cells += [_tex_cell(ours), _tex_cell(paper)]
        out.append(" & ".join(cells) + " \\\\" + ("" if n == len(order) - 1 else " \\addlinespace"))
    out += ["\\bottomrule"]
    if incomplete:
        listed = "; ".join(f"{k}: {v}" for k, v in incomplete.items()).replace("_", "\\_")
        out.append(f"\\multicolumn{{{4 + 2 * len(fields)}}}{{l}}{{$^\\dagger$ incomplete, aggregated over the "
                   f"runs finished: {listed}}} \\\\")
    out += ["\\end{tabular}", "\\end{table}"]
    return "\n".join(out)
