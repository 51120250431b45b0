"""The entry funnel against an unequipped intruder (logic parameter ``funnel_rho``) in all 8 partial
rows of Table 1, beside the default's runs of a table flown on the same machine.

With only AC2 equipped its intruder never publishes a plan, so ``funnel_rho`` binds for the whole
run and ``funnel_rho_equipped`` never does. Each run is the table's run (same spec, seed, streams)
with the funnel set; the default's figures come from that table's ``runs.jsonl`` (``--baseline``),
matched by run key, so both columns were flown on one code and one machine (compare_runs.py says
why that matters). Writes one line per run to ``OUT/runs.jsonl`` (resumable) and per row LDWC,
NMAC, smallest HMD, runs inside rho, mean AFD, and the largest AFD increase of one run, to
``OUT/summary.json`` and ``summary.md``.

    python benchmarks/funnel_partial.py --funnel 3 --baseline docs/results/table-2026-12-17d/runs.jsonl
        [--workers 2] [--out-dir docs/results/funnel_partial]
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from daa import table as tb  # noqa: E402
from daa.paper_table import ROWS_ALL  # noqa: E402
from world.provenance import code_fingerprint, machine  # noqa: E402

from compare_runs import load, run_key, this_codes_runs  # noqa: E402  (benchmarks/, the script's folder)

RHO_M = 1.8 * 1852.0  # the sided variant's horizontal separation (paper §III, 1.8 NM)


def _one(job: tuple) -> dict:
    from daa.runner import run_inprocess

    spec, funnel = job
    sc = spec.scenario()
    from world.scenario import scenario_from_dict, to_toml_dict

    sc = scenario_from_dict({**to_toml_dict(sc), "logic_settings": {**sc.logic_settings, "funnel_rho": funnel}})
    res = run_inprocess(sc)
    s = res.summary()
    return {"key": run_key(spec.key), "funnel_rho": funnel, "row": tb.row_id((spec.delay, spec.sensor_errors,
                                                                                   spec.equipage)),
            "ldwc": s["ldwc"], "nmac": s["nmac"], "hmd_m": s["hmd_m"], "afd_m": s["afd_m"],
            "degraded": s["degraded"], "solver_fallbacks": s["solver_fallbacks"]}


def _warm() -> None:
    from agent.sqp import warm_up_kernels

    warm_up_kernels()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--funnel", type=float, required=True, help="funnel length in rho against an unequipped intruder")
    ap.add_argument("--baseline", type=Path, required=True, help="runs.jsonl of a default table on this machine")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out-dir", type=Path, default=ROOT / "docs" / "results" / "funnel_partial")
    a = ap.parse_args()
    if not a.baseline.is_file():
        sys.exit(f"error: no baseline runs file {a.baseline}")
    base = load(a.baseline)
    rows = [r for r in ROWS_ALL if r[2] == "partial"]
    specs = tb.specs_for(rows, ["mpc"], 10)
    missing = [s.key for s in specs if run_key(s.key) not in base]
    if missing:
        sys.exit(f"error: {len(missing)} of the {len(specs)} runs are not in {a.baseline} (first: {missing[0]})")
    a.out_dir.mkdir(parents=True, exist_ok=True)
    runs_path = a.out_dir / "runs.jsonl"
    code = code_fingerprint()
    done = {r["key"]: r for r in this_codes_runs(runs_path, code) if r["funnel_rho"] == a.funnel}
    jobs = [(s, a.funnel) for s in specs if run_key(s.key) not in done]
    t0 = time.time()
    with open(runs_path, "a") as out, ProcessPoolExecutor(a.workers, initializer=_warm) as pool:
        for n, r in enumerate(pool.map(_one, jobs), 1):
            r["code"] = code
            out.write(json.dumps(r) + "\n")
            out.flush()
            done[r["key"]] = r
            if n % 25 == 0 or n == len(jobs):
                print(f"{n}/{len(jobs)} runs ({time.time() - t0:.0f} s)", flush=True)
    summary = []
    for row in rows:
        rid = tb.row_id(row)
        keys = [k for k, r in done.items() if r["row"] == rid]
        new = [done[k] for k in keys]
        old = [base[k] for k in keys]
        incr = max(n["afd_m"] - o["afd_m"] for n, o in zip(new, old))
        summary.append({"row": rid, "runs": len(keys),
                        "ldwc": [sum(r["ldwc"] for r in old), sum(r["ldwc"] for r in new)],
                        "nmac": [sum(r["nmac"] for r in old), sum(r["nmac"] for r in new)],
                        "min_hmd_m": [round(min(r["hmd_m"] for r in old), 1), round(min(r["hmd_m"] for r in new), 1)],
                        "inside_rho": [sum(r["hmd_m"] < RHO_M for r in old), sum(r["hmd_m"] < RHO_M for r in new)],
                        "mean_afd_m": [round(statistics.fmean(r["afd_m"] for r in old), 1),
                                       round(statistics.fmean(r["afd_m"] for r in new), 1)],
                        "largest_afd_increase_m": round(incr, 1),
                        "degraded_or_fallback": sum(bool(r["degraded"]) or r["solver_fallbacks"] > 0 for r in new)})
    doc = {"funnel_rho": a.funnel, "code": code, "machine": machine(), "baseline": str(a.baseline),
           "date": time.strftime("%Y-%m-%d"), "wall_s": round(time.time() - t0, 1), "rows": summary}
    (a.out_dir / "summary.json").write_text(json.dumps(doc, indent=1) + "\n")
    md = [f"| row | runs | LDWC (default / {a.funnel:g}ρ) | smallest HMD m | runs inside ρ | mean AFD m | "
          "largest AFD increase of one run m |", "|---|---|---|---|---|---|---|"]
    for r in summary:
        md.append(f"| {r['row']} | {r['runs']} | {r['ldwc'][0]} / {r['ldwc'][1]} | {r['min_hmd_m'][0]:.0f} / "
                  f"{r['min_hmd_m'][1]:.0f} | {r['inside_rho'][0]} / {r['inside_rho'][1]} | {r['mean_afd_m'][0]:.0f} / "
                  f"{r['mean_afd_m'][1]:.0f} ({100 * (r['mean_afd_m'][1] / r['mean_afd_m'][0] - 1):+.1f} %) | "
                  f"{r['largest_afd_increase_m']:.0f} |")
    (a.out_dir / "summary.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
