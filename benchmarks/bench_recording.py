"""Benchmark: the overhead of recording a run in Rerun (``daa run --record``), as a ratio of run time.

The same encounter runs alternately without and with the recorder, in this process, after one
warm-up run. Reported per variant: median wall time and median process CPU time (all threads, so
Rerun's background batcher and file writer are counted), and the time spent inside the recorder's
calls; overhead = with / without - 1. Target: < 10 %. Also checks that recording does not change
the run (same HMD and AFD). Writes benchmarks/results/recording.json (or --out).
Usage: python benchmarks/bench_recording.py [--reps 3] [--case 90/120] [--duration 600]
"""
from __future__ import annotations

import argparse
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from daa.recording import InProcessRecorder, new_run_id
from daa.runner import run_inprocess
from world.grid import paper_encounter

TARGET = 0.10


def run_plain(sc):
    return run_inprocess(sc)


def run_recorded(sc, path: Path):
    run_id = new_run_id(sc)
    rec = InProcessRecorder(path, run_id)
    in_rec = [0.0]

    def on_step(world, decisions):
        t0 = time.perf_counter()
        rec.on_step(world, decisions)
        in_rec[0] += time.perf_counter() - t0

    try:
        res = run_inprocess(sc, run_id, on_step=on_step)
    finally:
        t0 = time.perf_counter()
        rec.finish()
        in_rec[0] += time.perf_counter() - t0
    return res, in_rec[0]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "recording.json"))
    ap.add_argument("--case", default="90/120", help="relative track / AC2 speed (kt) of the paper grid")
    ap.add_argument("--equipage", default="partial")
    ap.add_argument("--duration", type=float, default=600.0, help="simulated seconds (the grid's 600 s)")
    ap.add_argument("--reps", type=int, default=3)
    args = ap.parse_args()
    h, v = map(float, args.case.split("/"))
    kw = {} if args.duration == 600.0 else {"duration": args.duration, "t_cpa": args.duration / 2}
    sc = paper_encounter(h, v, args.equipage, **kw)
    tmpdir = tempfile.TemporaryDirectory(prefix="bench_recording_")  # the .rrd files are removed at exit
    tmp = Path(tmpdir.name)
    run_plain(sc)  # warm-up: solver construction, imports
    rows = {"plain": [], "recorded": []}
    ref = None
    for rep in range(args.reps):
        for mode in ("plain", "recorded"):
            w0, c0 = time.perf_counter(), time.process_time()
            if mode == "plain":
                res, in_rec, size = run_plain(sc), 0.0, 0
            else:
                f = tmp / f"run{rep}.rrd"
                res, in_rec = run_recorded(sc, f)
                size = f.stat().st_size
            wall, cpu = time.perf_counter() - w0, time.process_time() - c0
            key = (res.metrics.hmd_m, res.metrics.afd_m)
            assert ref is None or key == ref, f"recording changed the run: {key} vs {ref}"
            ref = key
            rows[mode].append({"wall_s": wall, "cpu_s": cpu, "in_recorder_s": in_rec, "rrd_bytes": size})
            print(f"rep {rep} {mode:8s} wall {wall:6.2f} s  cpu {cpu:6.2f} s  in recorder {in_rec:5.2f} s"
                  + (f"  rrd {size / 1e6:.1f} MB" if size else ""), flush=True)
    med = {m: {k: float(np.median([r[k] for r in rs])) for k in ("wall_s", "cpu_s", "in_recorder_s", "rrd_bytes")}
           for m, rs in rows.items()}
    p, r = med["plain"], med["recorded"]
    out = {
        "machine": {"python": platform.python_version(), "cpu": platform.processor() or platform.machine()},
        "encounter": sc.name, "simulated_s": float(res.times[-1]), "reps": args.reps, "target_overhead": TARGET,
        "median": med,
        "overhead_wall": r["wall_s"] / p["wall_s"] - 1.0,
        "overhead_cpu": r["cpu_s"] / p["cpu_s"] - 1.0,
        "overhead_in_recorder": r["in_recorder_s"] / p["wall_s"],
        "runs": rows,
        "logged_per_step": "world: true position + trail per aircraft; separation, LoWC, NMAC per pair; "
                           "issued + in-effect command per aircraft. agent: plan, neighbour predictions, "
                           "command sent; status text on change. Nothing decimated.",
    }
    out["within_target"] = bool(max(out["overhead_wall"], out["overhead_cpu"]) < TARGET)
    print(f"{sc.name}, {out['simulated_s']:.0f} s simulated: plain {p['wall_s']:.2f} s, recorded {r['wall_s']:.2f} s"
          f" wall -> overhead {100 * out['overhead_wall']:+.1f} % wall, {100 * out['overhead_cpu']:+.1f} % CPU,"
          f" {100 * out['overhead_in_recorder']:.1f} % inside the recorder calls; .rrd {r['rrd_bytes'] / 1e6:.1f} MB"
          f"  (target < {100 * TARGET:.0f} %: {'ok' if out['within_target'] else 'EXCEEDED'})")
    from results_store import record

    record(Path(args.out), out, "the Rerun recorder's overhead on an in-process run (wall and CPU)")
    print(f"written: {args.out}")
    tmpdir.cleanup()


if __name__ == "__main__":
    main()
