"""Table 1: run the paper's encounter grid per row and logic, aggregate, write Markdown/CSV/JSON.

Each finished run is appended to ``runs.jsonl`` at once, so an interrupted table keeps what it
computed and a rerun skips the runs already there.
"""
from __future__ import annotations

import csv
import json
import multiprocessing as mp
import os
import time
from dataclasses import dataclass
from pathlib import Path

from daa.paper_table import PAPER, ROWS_ALL, ROWS_DETERMINISTIC
from world.grid import AC2_SPEEDS_KT, RELATIVE_TRACKS_DEG, paper_encounter
from world.metrics import RunMetrics, aggregate_row

# Logic labels of the table: logic, MPC variant, delay policy
LOGICS = {
    "mpc": ("mpc", "sided", "predict"),  # ours: passing side + plan exchange + pi_predict
    "mpc-paper": ("mpc", "paper", "delay"),  # eq. (2) as printed with the paper's pi_delay
    "acasxu": ("acasxu", "sided", "common"),  # ACAS Xu networks; delay applies as pi_common
}


@dataclass(frozen=True)
class RunSpec:
    logic: str
    delay: str
    sensor_errors: bool
    equipage: str
    rel_track: float
    speed_kt: float
    seed: int

    @property
    def key(self) -> str:
        return (f"{self.logic}|{self.delay}|{'sens' if self.sensor_errors else 'nosens'}|{self.equipage}|"
                f"{int(self.rel_track)}|{int(self.speed_kt)}|{self.seed}")

    def scenario(self):
        logic, variant, policy = LOGICS[self.logic]
        return paper_encounter(self.rel_track, self.speed_kt, self.equipage, delay=self.delay,
                               sensor_errors=self.sensor_errors, seed=self.seed, logic=logic,
                               variant=variant, policy=policy)


def specs_for(rows, logics, seeds_stochastic: int = 10) -> list[RunSpec]:
    out = []
    for (delay, sens, eq) in rows:
        stochastic = delay == "stoch" or sens
        seeds = range(seeds_stochastic) if stochastic else [0]
        for lg in logics:
            for h in RELATIVE_TRACKS_DEG:
                for v in AC2_SPEEDS_KT:
                    for s in seeds:
                        out.append(RunSpec(lg, delay, sens, eq, h, v, s))
    return out


def run_one(spec: RunSpec) -> dict:
    from daa.runner import run_inprocess

    t0 = time.perf_counter()
    res = run_inprocess(spec.scenario())
    out = {"key": spec.key, "spec": spec.__dict__, **res.summary(), "wall_s": time.perf_counter() - t0}
    return out


def load_done(path: Path) -> dict[str, dict]:
    done = {}
    if path.exists():
        for line in path.read_text().splitlines():
            try:
                rec = json.loads(line)
                done[rec["key"]] = rec
            except (json.JSONDecodeError, KeyError):
                continue  # a line cut by an interruption: that run is simply redone
    return done


def run_specs(specs: list[RunSpec], out_dir: Path, workers: int = 2, progress=None) -> dict[str, dict]:
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "runs.jsonl"
    done = load_done(path)
    todo = [s for s in specs if s.key not in done]
    if progress:
        progress(len(specs) - len(todo), len(specs))
    if todo:
        ctx = mp.get_context("fork" if os.name == "posix" else "spawn")
        with ctx.Pool(max(1, workers)) as pool, path.open("a") as f:
            for rec in pool.imap_unordered(run_one, todo):
                f.write(json.dumps(rec) + "\n")
                f.flush()
                done[rec["key"]] = rec
                if progress:
                    progress(len(done), len(specs))
    return {s.key: done[s.key] for s in specs}


def _metrics(rec: dict) -> RunMetrics:
    return RunMetrics(ldwc=rec["ldwc"], nmac=rec["nmac"], hmd_m=rec["hmd_m"], afd_m=rec["afd_m"],
                      first_ldwc_t=rec.get("first_ldwc_t"))


def aggregate(specs: list[RunSpec], recs: dict[str, dict]) -> list[dict]:
    rows = []
    groups: dict[tuple, list[dict]] = {}
    for s in specs:
        groups.setdefault((s.delay, s.sensor_errors, s.equipage, s.logic), []).append(recs[s.key])
    for (delay, sens, eq, logic), rs in groups.items():
        st = aggregate_row([_metrics(r) for r in rs]).to_dict()
        rows.append({"delay": delay, "sensor_errors": sens, "equipage": eq, "logic": logic, **st,
                     "solve_median_s": _median([r["solve_time_s"][k].get("median") for r in rs
                                                for k in r["solve_time_s"] if r["solve_time_s"][k].get("n")])})
    return rows


def _median(v):
    v = sorted(x for x in v if x is not None)
    return v[len(v) // 2] if v else None


def markdown(rows: list[dict], logics: list[str]) -> str:
    head = ["delay", "sensor", "DAA equipped"]
    for lg in logics:
        head += [f"{lg} LDWC %", f"{lg} NMAC %", f"{lg} HMD mean (SD)", f"{lg} AFD mean (SD)"]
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
        for ref in ("mpc_paper", "acasxu_caveat"):
            p = PAPER[(d, s, e)][ref]
            cells.append(f"{p['ldwc_pct']:.2f} / {p['hmd_mean']:.0f} / {p['afd_mean']:.0f}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_outputs(rows: list[dict], recs: dict[str, dict], logics: list[str], out_dir: Path, settings: dict) -> str:
    md = markdown(rows, logics)
    (out_dir / "table.md").write_text(md + "\n")
    with (out_dir / "table.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0].keys()))
        w.writeheader()
        w.writerows(rows)
    (out_dir / "table.json").write_text(json.dumps({"settings": settings, "rows": rows,
                                                     "runs": list(recs.values())}, indent=1))
    return md


def rows_named(name: str):
    if name == "deterministic":
        return ROWS_DETERMINISTIC
    if name == "all":
        return ROWS_ALL
    raise ValueError(f"--rows must be 'deterministic' or 'all', got {name!r}")
