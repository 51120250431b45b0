"""Traffic runs in one process on the simulated clock at a growing number of aircraft, at a fixed
density (the airspace grows with the count): the wall time per tick, per aircraft-tick, and the
share of it in the logics' reported decisions.

Each count is one run of ``world.traffic.traffic_scenario`` (``daa traffic``'s generator) for
``--duration`` s with every aircraft equipped with ``--logic``; the count is the mean number in the
airspace (the run's flights include those entering meanwhile). Single timings scatter by up to 2x
between hours here: compare the ratios within one run.

    python benchmarks/bench_traffic_scale.py [--counts 25,50,100,200] [--density 100] [--duration 60]
                                             [--logic mpc] [--surveillance-range-nm 20]
                                             [--out benchmarks/results/traffic_scale.json]
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from daa.runner import run_inprocess  # noqa: E402
from daa.table import table_logic  # noqa: E402
from results_store import record  # noqa: E402
from world.provenance import machine  # noqa: E402
from world.traffic import DENSITY_AREA_NM2, TrafficSpec, traffic_scenario  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--counts", default="25,50,100,200")
    ap.add_argument("--density", type=float, default=100.0, help="aircraft per 10,000 NM²")
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--logic", default="mpc")
    ap.add_argument("--surveillance-range-nm", type=float, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "traffic_scale.json")
    a = ap.parse_args()
    p = table_logic(a.logic)
    rows = []
    for n in [int(x) for x in a.counts.split(",")]:
        radius_nm = math.sqrt(n * DENSITY_AREA_NM2 / (math.pi * a.density))
        spec = TrafficSpec(a.density, a.seed, radius_nm, a.duration, logic=p.logic, logic_settings=p.settings or None,
                           policy=p.resolved_policy(), surveillance_range_nm=a.surveillance_range_nm)
        sc, drawn = traffic_scenario(spec)
        t0 = time.perf_counter()
        res = run_inprocess(sc, run_id="scale")
        wall = time.perf_counter() - t0
        ticks = len(res.times) - 1
        flying = sum(min(last, ticks - 1) - first + 1 for first, last in res.flights.values() if first < ticks)
        solves = np.array([t for v in res.solve_times.values() for t in v])
        row = {"mean_count": n, "radius_nm": radius_nm, "flights": drawn["flights"],
               "at_start": drawn["entered_at_start"], "ticks": ticks, "aircraft_ticks": flying,
               "wall_s": wall, "wall_per_tick_s": wall / ticks, "wall_per_aircraft_tick_ms": 1e3 * wall / flying,
               "decision_median_ms": float(np.median(solves) * 1e3) if solves.size else None,
               "decision_share": float(solves.sum() / wall) if solves.size else None,
               "status": "degraded" if res.degraded else "ok", "degraded": res.degraded,
               "ldwc_pairs": len(res.traffic["ldwc_pairs"]), "nmac_pairs": len(res.traffic["nmac_pairs"])}
        rows.append(row)
        print(f"{n:4d} aircraft (r {radius_nm:.1f} NM, {drawn['flights']} flights): {wall:7.1f} s, "
              f"{row['wall_per_tick_s']:.3f} s/tick, {row['wall_per_aircraft_tick_ms']:.2f} ms/aircraft-tick, "
              f"decisions {100 * (row['decision_share'] or 0):.0f} % of the wall, {row['status']}", flush=True)
    per = [r["wall_per_aircraft_tick_ms"] for r in rows]
    out = {"logic": a.logic, "density": a.density, "duration_s": a.duration, "seed": a.seed,
           "surveillance_range_nm": a.surveillance_range_nm, "rows": rows,
           "per_aircraft_tick_largest_over_smallest": max(per) / min(per), "machine": machine()}
    record(a.out, out, "in-process traffic runs at a fixed density and a growing count: wall per tick and per aircraft-tick")
    print(f"per aircraft-tick, largest / smallest: {out['per_aircraft_tick_largest_over_smallest']:.2f}; written {a.out}")
    return 0 if all(r["status"] == "ok" for r in rows) else 3


if __name__ == "__main__":
    sys.exit(main())
