"""The density experiment: random traffic at several densities, flown by each logic and by none.

Each (logic, density, seed) is one in-process run of ``world.traffic.traffic_scenario`` on the Dask
sweep (``daa.sweep``: ``runs.jsonl`` written as runs finish, resumed by key). The same (density,
seed) is flown with no logic too (``none``: every aircraft on its route), so the domino effect of a
logic is measured against the same traffic (``world.conflicts.domino``). The results: per logic and
density, over the seeds, the conflicts, losses of well clear, of rho, NMACs (``world.conflicts``),
the AFD per flight, the domino effect parameter and the domino conflicts; as ``traffic.md``,
``traffic.json`` and ``traffic.png``.
"""
from __future__ import annotations

import hashlib
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from bus_schemas.logics import logic_spec
from bus_schemas.vocabulary import NO_LOGIC
from daa.sweep import RUNS_FILE, run_sweep
from daa.table import table_logic
from world.conflicts import domino
from world.provenance import code_fingerprint, machine, networks_fingerprint
from world.traffic import TrafficSpec, traffic_scenario

DENSITIES = (50.0, 100.0, 200.0, 300.0)  # aircraft per 10,000 NM^2: 2.3, 4.5, 9 and 13.6 in the default airspace
METRICS = ("conflicts", "ldwc", "rho_losses", "nmac")


@dataclass(frozen=True)
class TrafficRun:
    logic: str  # a preset or logic (``daa logics``), or "none"
    density: float
    seed: int
    radius_nm: float = 12.0
    duration_s: float = 900.0
    equipped_share: float = 1.0
    delay: str = "auto"
    sensor_errors: bool = False
    surveillance_range_nm: float | None = None
    config: str | None = None  # a user's logic configuration (Preset JSON), as a table's

    def spec(self) -> TrafficSpec:
        p = table_logic(self.logic, self.config)
        return TrafficSpec(self.density, self.seed, self.radius_nm, self.duration_s,
                           equipped_share=self.equipped_share, logic=p.logic, logic_settings=p.settings or None,
                           delay=self.delay, sensor_errors=self.sensor_errors, policy=p.resolved_policy(),
                           surveillance_range_nm=self.surveillance_range_nm)

    @property
    def key(self) -> str:
        k = (f"traffic|{self.logic}|d={self.density:g}|seed={self.seed}|r={self.radius_nm:g}|T={self.duration_s:g}|"
             f"eq={self.equipped_share:g}|{self.delay}|{'sens' if self.sensor_errors else 'nosens'}")
        if self.surveillance_range_nm is not None:
            k += f"|range={self.surveillance_range_nm:g}"
        if self.config is not None:
            k += f"|config={hashlib.sha256(self.config.encode()).hexdigest()[:12]}"
        k += f"|code={code_fingerprint()}"
        if logic_spec(table_logic(self.logic, self.config).logic).name == "acasxu":
            k += f"|nets={networks_fingerprint()}"
        return k


def runs_for(logics, densities=DENSITIES, seeds: int = 5, **common) -> list[TrafficRun]:
    """Every (logic, density, seed), and the same traffic with no logic (the domino effect's base)."""
    labels = list(dict.fromkeys([*logics, NO_LOGIC]))
    return [TrafficRun(lg, float(d), s, **common) for d in densities for s in range(seeds) for lg in labels]


def run_one(run: TrafficRun) -> dict:
    """One traffic run: its key, the run's description, the density metrics, the AFD per flight,
    status and the machine (the pairs' HMDs and the events are left out: thousands of pairs)."""
    from daa.runner import run_inprocess

    t0 = time.perf_counter()
    sc, drawn = traffic_scenario(run.spec())
    res = run_inprocess(sc, run_id="traffic")
    wall = time.perf_counter() - t0
    afd = {str(k): float(v) for k, v in res.metrics.afd_by_aircraft.items()}
    exited = sum(1 for i, (_, last) in res.flights.items() if last < len(res.times) - 1)
    solves = [t for v in res.solve_times.values() for t in v]
    return {"key": run.key, "run": asdict(run), "scenario": sc.name, "seed": sc.seed, "drawn": drawn,
            "status": "degraded" if res.degraded else "ok", "degraded": res.degraded,
            "flights": len(res.flights), "exited": exited, "traffic": res.traffic,
            "afd_per_flight_m": float(np.mean(list(afd.values()))) if afd else 0.0, "afd_by_aircraft": afd,
            "hmd_m": float(res.metrics.hmd_m), "solve_time_total_s": float(sum(solves)),
            "decisions": len(solves), "wall_s": wall, "machine": machine(),
            # what made a degraded run so: the first few events of each kind that degrades
            "degrading_events": {k: [e for e in res.events if e["kind"] == k][:5]
                                 for k in ("solver_fallback", "command_missed", "decision_failed",
                                           "command_clipped", "command_refused") if any(e["kind"] == k for e in res.events)}}


def _stats(v: list[float]) -> dict:
    a = np.asarray([x for x in v if x is not None], dtype=float)
    if a.size == 0:
        return {"mean": None, "sd": None, "n": 0}
    return {"mean": float(a.mean()), "sd": float(a.std(ddof=1)) if a.size > 1 else 0.0, "n": int(a.size)}


def finished(runs: list[TrafficRun], recs: dict[str, dict]) -> list[tuple[TrafficRun, dict]]:
    """The runs of ``runs`` that are in ``recs`` (by key), each with its record."""
    return [(r, recs[r.key]) for r in runs if r.key in recs]


def recorded(path: Path) -> list[tuple[TrafficRun, dict]]:
    """Every run of a ``runs.jsonl``, rebuilt from its record (whatever code made it: its key says)."""
    from daa.sweep import load_done

    return [(TrafficRun(**rec["run"]), rec) for rec in load_done(Path(path)).values()
            if rec["key"].startswith("traffic|")]


def aggregate(done: list[tuple[TrafficRun, dict]]) -> list[dict]:
    """Per (logic, density): each metric's mean and SD over the seeds (per run), the totals of the
    losses, the AFD per flight, and the domino effect against the same traffic with no logic."""
    base = {(r.density, r.seed): rec for r, rec in done if r.logic == NO_LOGIC}
    groups: dict[tuple[str, float], list[dict]] = {}
    for r, rec in done:
        groups.setdefault((r.logic, r.density), []).append((r, rec))
    out = []
    for (lg, d), items in groups.items():
        row = {"logic": lg, "density": d, "runs": len(items),
               "flights": _stats([rec["flights"] for _, rec in items]),
               "afd_per_flight_m": _stats([rec["afd_per_flight_m"] for _, rec in items]),
               "degraded": sum(rec["status"] != "ok" for _, rec in items)}
        for m in METRICS:
            vals = [rec["traffic"][m] for _, rec in items]
            row[m] = {**_stats(vals), "total": int(sum(vals))}
        dom = [domino(rec["traffic"], base[(r.density, r.seed)]["traffic"]) for r, rec in items
               if (r.density, r.seed) in base and lg != NO_LOGIC]  # no logic is the base itself
        row["dep"] = _stats([x["dep"] for x in dom])
        row["domino_conflicts"] = _stats([x["domino_conflicts"] for x in dom])
        row["ipr"] = _stats([x["ipr"] for x in dom])
        out.append(row)
    out.sort(key=lambda r: (r["logic"] != NO_LOGIC, r["logic"], r["density"]))
    return out


def _cell(s: dict, nd: int = 1) -> str:
    if s.get("mean") is None:
        return "-"
    return f"{s['mean']:.{nd}f} ± {s['sd']:.{nd}f}"


def markdown(rows: list[dict]) -> str:
    head = ("| logic | density /10k NM² | runs | flights | conflicts | LDWC (total) | < rho (total) | NMAC (total) "
            "| AFD / flight (m) | DEP | domino conflicts | IPR |")
    lines = [head, "|" + "|".join(["---"] * 12) + "|"]
    for r in rows:
        lines.append(f"| {r['logic']} | {r['density']:g} | {r['runs']} | {_cell(r['flights'])} | {_cell(r['conflicts'])} "
                     f"| {_cell(r['ldwc'])} ({r['ldwc']['total']}) | {_cell(r['rho_losses'])} ({r['rho_losses']['total']}) "
                     f"| {_cell(r['nmac'])} ({r['nmac']['total']}) | {_cell(r['afd_per_flight_m'], 0)} "
                     f"| {_cell(r['dep'], 2)} | {_cell(r['domino_conflicts'])} | {_cell(r['ipr'], 2)} |")
    return "\n".join(lines)


def plot(rows: list[dict], path: Path) -> None:
    """Each metric against density, a line per logic (mean over the seeds, bars one SD)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [("conflicts", "conflicts per run"), ("ldwc", "losses of well clear per run"),
              ("dep", "domino effect parameter"), ("afd_per_flight_m", "AFD per flight (m)")]
    fig, axes = plt.subplots(2, 2, figsize=(10, 7.5))
    colour = {lg: f"C{i}" for i, lg in enumerate(dict.fromkeys(r["logic"] for r in rows))}  # one per logic, every panel
    for ax, (m, title) in zip(axes.flat, panels):
        for lg in colour:
            pts = [(r["density"], r[m]["mean"], r[m]["sd"]) for r in rows if r["logic"] == lg and r[m]["mean"] is not None]
            if m == "dep" and lg == NO_LOGIC:
                continue
            if pts:
                x, y, e = zip(*pts)
                ax.errorbar(x, y, yerr=e, marker="o", capsize=3, label=lg, color=colour[lg])
        ax.set_title(title)
        ax.set_xlabel("aircraft per 10,000 NM²")
        ax.grid(alpha=0.3)
    axes.flat[0].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_experiment(runs: list[TrafficRun], out: Path, workers: int = 2, scheduler: str | None = None,
                   progress=True) -> dict[str, dict]:
    return run_sweep(runs, Path(out) / RUNS_FILE, run_one, workers=workers, scheduler=scheduler,
                     progress=progress, description="traffic")


def write_outputs(rows: list[dict], out: Path, settings: dict) -> str:
    out = Path(out)
    md = markdown(rows)
    (out / "traffic.md").write_text(md + "\n")
    (out / "traffic.json").write_text(json.dumps({"settings": settings, "rows": rows}, indent=1) + "\n")
    plot(rows, out / "traffic.png")
    return md
