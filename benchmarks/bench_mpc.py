"""Benchmark: one MPC solve (median, p95) and one 600 s encounter, for the default and paper variants.

Prints the figures and writes them to benchmarks/results/mpc.json (or --out). Timing only: the
tests check behaviour. Speeds on this noisy 2-core machine are best compared as ratios.
Usage: python benchmarks/bench_mpc.py [--out FILE] [--cases 90/120,45/120]
"""
from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np

from daa.runner import run_inprocess
from world.grid import paper_encounter


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "mpc.json"))
    ap.add_argument("--cases", default="90/120,45/120")
    ap.add_argument("--equipage", default="partial")
    args = ap.parse_args()
    out = {"machine": {"python": platform.python_version(), "cpu": platform.processor() or platform.machine()},
           "runs": []}
    for variant, policy in (("sided", "predict"), ("paper", "delay")):
        for case in args.cases.split(","):
            h, v = map(float, case.split("/"))
            sc = paper_encounter(h, v, args.equipage, variant=variant, policy=policy, delay="auto")
            t0 = time.perf_counter()
            res = run_inprocess(sc)
            wall = time.perf_counter() - t0
            solves = np.array([s for st in res.solve_times.values() for s in st if s > 0])
            row = {"variant": variant, "policy": policy, "encounter": sc.name, "run_wall_s": wall,
                   "simulated_s": float(res.times[-1]), "n_solves": int(solves.size),
                   "solve_median_ms": float(np.median(solves) * 1e3) if solves.size else None,
                   "solve_p95_ms": float(np.percentile(solves, 95) * 1e3) if solves.size else None,
                   "solve_max_ms": float(solves.max() * 1e3) if solves.size else None,
                   "solve_total_s": float(solves.sum()), "hmd_m": res.metrics.hmd_m, "afd_m": res.metrics.afd_m}
            out["runs"].append(row)
            print(f"{variant:6s} {sc.name:28s} run {wall:6.1f} s for {row['simulated_s']:.0f} s simulated;"
                  f" {row['n_solves']} solves, median {row['solve_median_ms']:.1f} ms, p95 {row['solve_p95_ms']:.1f} ms,"
                  f" max {row['solve_max_ms']:.0f} ms", flush=True)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1))
    print(f"written: {args.out}")


if __name__ == "__main__":
    main()
