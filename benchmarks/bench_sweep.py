"""Benchmark: the wall time of a Table 1 sweep on Dask, and how it splits into MPC/ACAS Xu solve time
(the sum of the agents' solve_time_s), the rest of each run (simulation, bus, codec), and the sweep's
own overhead (cluster start and stop, dispatch, idle workers).

Each benchmark runs a fresh sweep (in a new temporary folder unless --work-dir is given: a folder
with runs already in it would only be resumed). Prints the figures and writes them to
benchmarks/results/sweep.json (or --out), with a projection of the full sweep from the measured
mean run times.

Usage:
  python benchmarks/bench_sweep.py                          # default: 1 row x 8 encounters x mpc,acasxu, ~2-3 min
  python benchmarks/bench_sweep.py --rows all --logic mpc,acasxu   # the full 16-row sweep (~25 min on 2 cores)
  python benchmarks/bench_sweep.py --scheduler tcp://host:8786     # on a user's cluster
"""
from __future__ import annotations

import argparse
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path

from daa import table as tb
from daa.paper_table import ROWS_ALL
from daa.sweep import close_client, open_client, run_sweep
from world.provenance import machine


def _solve_total(rec: dict) -> float:
    return sum(float(st.get("total", 0.0)) for st in rec.get("solve_time_s", {}).values() if st.get("n"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rows", default="auto-nosens-partial", help="deterministic | stochastic | all | row ids")
    ap.add_argument("--logic", default="mpc,acasxu", help="comma-separated logics")
    ap.add_argument("--encounters", default=None, help="TRACK/SPEED pairs (default: the 8)")
    ap.add_argument("--seeds", type=int, default=10, help="runs per encounter of a stochastic row")
    ap.add_argument("--t-cpa", type=float, default=None)
    ap.add_argument("--duration", type=float, default=None)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--scheduler", default=None)
    ap.add_argument("--work-dir", default=None, help="runs folder (default: a new temporary one)")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "sweep.json"))
    args = ap.parse_args()

    logics = [s.strip() for s in args.logic.split(",") if s.strip()]
    specs = tb.specs_for(tb.rows_named(args.rows), logics, args.seeds, encounters=tb.encounters_named(args.encounters),
                         t_cpa=args.t_cpa, duration=args.duration)
    work = Path(args.work_dir) if args.work_dir else Path(tempfile.mkdtemp(prefix="bench_sweep_"))
    print(f"{len(specs)} runs ({args.rows}; {', '.join(logics)}) on "
          f"{args.scheduler or f'a LocalCluster of {args.workers} workers'}; runs in {work}", flush=True)

    load_before = os.getloadavg()[0] if hasattr(os, "getloadavg") else None  # a shared machine: say how busy
    t0 = time.perf_counter()
    client, cluster = open_client(args.workers, args.scheduler)
    n_workers = len(client.scheduler_info()["workers"])
    t1 = time.perf_counter()
    try:
        recs = run_sweep(specs, work / "runs.jsonl", tb.run_one, client=client, progress=True, description="bench")
    finally:
        t2 = time.perf_counter()
        close_client(client, cluster)
    t3 = time.perf_counter()

    sweep_s = t2 - t1
    runs = list(recs.values())
    run_wall = sum(r["wall_s"] for r in runs)
    solve = sum(_solve_total(r) for r in runs)
    per_logic = {}
    for lg in logics:
        rs = [r for r in runs if r["spec"]["logic"] == lg]
        if rs:
            per_logic[lg] = {"runs": len(rs), "run_wall_s_sum": sum(r["wall_s"] for r in rs),
                             "run_wall_s_mean": statistics.fmean(r["wall_s"] for r in rs),
                             "solve_s_sum": sum(_solve_total(r) for r in rs),
                             "solve_share_of_run": sum(_solve_total(r) for r in rs) / max(1e-9, sum(r["wall_s"] for r in rs))}
    # the full 16-row sweep of these logics, projected from the mean run times measured here
    full = tb.specs_for(ROWS_ALL, logics, 10)
    proj = sum(per_logic[s.logic]["run_wall_s_mean"] for s in full if s.logic in per_logic) / max(1, n_workers)
    out = {
        "machine": {"python": platform.python_version(), **machine(),
                    "cores": os.cpu_count(), "load_avg_1min_before": load_before,
                    "load_avg_1min_after": os.getloadavg()[0] if hasattr(os, "getloadavg") else None},
        "config": {"rows": args.rows, "logics": logics, "encounters": args.encounters or "all 8", "seeds": args.seeds,
                   "t_cpa_s": args.t_cpa, "duration_s": args.duration, "workers": n_workers,
                   "scheduler": args.scheduler or "LocalCluster", "runs": len(runs)},
        "wall_s": t3 - t0,
        "cluster_start_s": t1 - t0,
        "sweep_s": sweep_s,
        "cluster_close_s": t3 - t2,
        "runs_per_min": 60.0 * len(runs) / sweep_s if sweep_s > 0 else None,
        "sum_run_wall_s": run_wall,  # time inside run_one on the workers
        "sum_solve_s": solve,  # of which the agents' solve time (MPC NLP / ACAS Xu networks)
        "sum_run_other_s": run_wall - solve,  # simulation, bus, codec, Python, in the runs
        "dispatch_idle_s": n_workers * sweep_s - run_wall,  # worker-seconds not spent in a run
        "parallel_efficiency": run_wall / (n_workers * sweep_s) if sweep_s > 0 else None,
        "per_logic": per_logic,
        "projected_full_sweep": {"rows": "all (16)", "logics": logics, "runs": len(full),
                                 "wall_h_on_these_workers": proj / 3600.0},
    }
    print(f"wall {out['wall_s']:.1f} s = cluster start {out['cluster_start_s']:.1f} + sweep {sweep_s:.1f} "
          f"+ close {out['cluster_close_s']:.1f} s; {len(runs)} runs, {out['runs_per_min']:.1f} runs/min")
    print(f"worker time {n_workers} x {sweep_s:.1f} s = {n_workers * sweep_s:.1f} s: in runs {run_wall:.1f} s "
          f"(solve {solve:.1f} s, rest of the run {run_wall - solve:.1f} s), dispatch/idle "
          f"{out['dispatch_idle_s']:.1f} s; parallel efficiency {out['parallel_efficiency']:.0%}")
    for lg, p in per_logic.items():
        print(f"  {lg:9s} {p['runs']:4d} runs, mean run {p['run_wall_s_mean']:.1f} s, solve share {p['solve_share_of_run']:.0%}")
    print(f"projected full 16-row sweep ({len(full)} runs, {', '.join(logics)}): "
          f"{out['projected_full_sweep']['wall_h_on_these_workers']:.1f} h on {n_workers} workers")
    from results_store import record

    record(Path(args.out), out, "a table sweep's wall time on the embedded Dask cluster, split into cluster "
                                "start, runs and solving")
    print(f"written: {args.out}")


if __name__ == "__main__":
    main()
