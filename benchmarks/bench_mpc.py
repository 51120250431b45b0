"""Benchmark: the MPC's fast path (SQP, agent/sqp.py) and its IPOPT reference side by side.

Each configuration flies the same 600 s paper encounters in this process, one after the other, and
reports per MPC solve (steps that only follow the reference are not solves) the median, p95, p99
and max, plus the wall time of the encounter and its HMD / AFD; then the fast path's speed-up over
IPOPT as ratios of medians and of wall times measured in this same run (the machine is shared and
noisy: compare ratios, not absolute figures). Configurations: sqp (the default: move blocking,
real-time iterations, 1 a step in steady flight, up to 3 in transients), sqp-numpy (the same
without the compiled loops of agent/sqp_kernels.py), sqp unblocked (every free
turn rate an unknown of the QP), sqp converged (to 0.001 deg/s, up to 40 iterations a step), ipopt
(the same planner); the planner before issue 31 (eq. (2)'s tracking cost, N = 120, band rows) on both
solvers; and the fast path at N = 240. Timing only: the tests check behaviour.

Usage: python benchmarks/bench_mpc.py [--cases 90/120/partial/auto,45/120/all/slow] [--no-horizons] [--quick]
       [--out benchmarks/results/mpc.json]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from daa.runner import run_inprocess
from world.grid import paper_encounter

# The planner before issue 31: eq. (2)'s tracking cost over the paper's 120 s, the band-shaped side rows
TRACK_120 = {"cost": "track", "horizon": 120, "side_shape": "band", "sqp_block_far": 0}
CONFIGS = {  # label: logic parameters
    # the default planner (cost afd, N = 300, disk rows): move blocking (20 fine, blocks of 4, from the
    # 60th of 10), real-time iterations
    "sqp": {"solver": "sqp"},
    "sqp-numpy": {"solver": "sqp", "sqp_compiled": False},  # the same, without the compiled loops (agent/sqp_kernels.py)
    "sqp-unblocked": {"solver": "sqp", "sqp_block_len": 1},  # every free turn rate an unknown of the QP
    "sqp-converged": {"solver": "sqp", "sqp_max_iter": 40, "sqp_step_tol_deg": 0.001},
    "ipopt": {"solver": "ipopt"},
    "sqp-track-120": {"solver": "sqp", **TRACK_120},  # the fast path before issue 31
    "ipopt-track-120": {"solver": "ipopt", **TRACK_120},
}
HORIZONS = (240,)
SLOW_CONFIGS = ("sqp-numpy", "sqp-unblocked")  # --quick leaves these out


def fly(case: str, params: dict) -> dict:
    h, v, eq, d = case.split("/")
    sc = paper_encounter(float(h), float(v), eq, delay=d, logic_settings=params)
    t0 = time.perf_counter()
    res = run_inprocess(sc)
    wall = time.perf_counter() - t0
    s = np.array([x for st in res.solve_times.values() for x in st if x > 0]) * 1e3
    q = (lambda p: float(np.percentile(s, p))) if s.size else (lambda p: None)
    return {"encounter": case, "params": params, "run_wall_s": wall, "n_solves": int(s.size),
            "solve_median_ms": q(50), "solve_p95_ms": q(95), "solve_p99_ms": q(99),
            "solve_max_ms": float(s.max()) if s.size else None, "solve_total_s": float(s.sum() / 1e3),
            "hmd_m": res.metrics.hmd_m, "afd_m": res.metrics.afd_m, "ldwc": res.metrics.ldwc,
            "nmac": res.metrics.nmac, "solver_fallbacks": res.summary()["solver_fallbacks"]}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "mpc.json"))
    ap.add_argument("--cases", default="90/120/partial/auto,45/120/all/slow",
                    help="TRACK/SPEED/EQUIPAGE/DELAY, comma-separated")
    ap.add_argument("--no-horizons", action="store_true", help="skip the N = 240 run")
    ap.add_argument("--quick", action="store_true", help=f"skip {', '.join(SLOW_CONFIGS)}")
    args = ap.parse_args()
    out = {"machine": {"python": platform.python_version(), "cpu": platform.processor() or platform.machine(),
                       "cores": os.cpu_count(), "load_avg_at_start": os.getloadavg()},
           "note": "per-solve times of one process; ratios are within this run", "runs": [], "ratios": []}
    configs = {k: v for k, v in CONFIGS.items() if not (args.quick and k in SLOW_CONFIGS)}
    if not args.no_horizons:
        configs.update({f"sqp-N{n}": {"solver": "sqp", "horizon": n} for n in HORIZONS})
    for case in args.cases.split(","):
        by = {}
        for label, params in configs.items():
            row = {"config": label, **fly(case, params)}
            by[label] = row
            out["runs"].append(row)
            print(f"{case:22s} {label:14s} wall {row['run_wall_s']:6.1f} s  solves {row['n_solves']:4d}  median "
                  f"{row['solve_median_ms']:7.2f}  p95 {row['solve_p95_ms']:7.2f}  p99 {row['solve_p99_ms']:7.2f}  "
                  f"max {row['solve_max_ms']:7.1f} ms   HMD {row['hmd_m']:6.0f} m  AFD {row['afd_m']:6.0f} m", flush=True)
        pairs = [(f, "ipopt") for f in ("sqp", "sqp-numpy", "sqp-unblocked", "sqp-converged")]
        pairs += [("sqp-track-120", "ipopt-track-120"), ("sqp", "sqp-track-120")]
        for fast, ref in pairs:
            if fast not in by or ref not in by:
                continue
            r = {"encounter": case, "fast": fast, "reference": ref,
                 "median_ratio": by[ref]["solve_median_ms"] / by[fast]["solve_median_ms"],
                 "p99_ratio": by[ref]["solve_p99_ms"] / by[fast]["solve_p99_ms"],
                 "wall_ratio": by[ref]["run_wall_s"] / by[fast]["run_wall_s"],
                 "afd_change": by[fast]["afd_m"] / by[ref]["afd_m"] - 1.0}
            out["ratios"].append(r)
            print(f"{case:22s} {ref} / {fast}: median x{r['median_ratio']:.2f}, p99 x{r['p99_ratio']:.2f}, "
                  f"wall x{r['wall_ratio']:.2f}; AFD {100 * r['afd_change']:+.1f} %", flush=True)
        partial = Path(args.out).with_suffix(".partial.json")
        partial.parent.mkdir(parents=True, exist_ok=True)
        partial.write_text(json.dumps(out, indent=1))  # after each encounter: partial results kept
    from results_store import record

    record(Path(args.out), out, "the MPC's solvers side by side on the same encounters: solve times and their ratios")
    partial.unlink(missing_ok=True)
    print(f"written: {args.out}")


if __name__ == "__main__":
    main()
