"""One MPC agent's decision time against the number of aircraft in the airspace, at a fixed local
density: with the neighbour filters (agent/neighbours.py) it should stay flat, and without them (every
aircraft predicted: the full set) grow with the count.

The own aircraft flies north at 120 kt from the centre of a disk whose area grows with the count, so
the density is the same at every count (``--density``, aircraft per 10,000 NM², the unit of
density experiments: Hoekstra and Ellerbroek); the others are placed uniformly in it (never within
rho of the own aircraft), with random headings, 100-140 kt and a waypoint 60 km ahead (predicted by
their intent paths, as unequipped traffic). For each count and seed the agent decides at ticks 0-5
with the traffic moved straight between ticks; ticks 3-5 are timed (warm). Single timings scatter by
up to 2x between hours here: compare the ratios within one run.

    python benchmarks/bench_neighbours.py [--counts 10,25,50,100,200] [--seeds 8] [--density 20]
                                          [--out benchmarks/results/neighbours.json]
"""
from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import agent.mpc_logic as mpc_logic  # noqa: E402
from agent.mpc_logic import MpcLogic, logic_config  # noqa: E402
from agent.types import OwnState, Pose, Track  # noqa: E402
from bus_schemas.logic_settings import MpcSettings  # noqa: E402
from bus_schemas.units import KT, NM  # noqa: E402
from bus_schemas.vocabulary import MAX_TURN_RATE_RAD  # noqa: E402
from world.provenance import code_fingerprint, machine  # noqa: E402

RHO = 1.8 * NM  # m, the paper's separation radius (§IV)
AREA_UNIT_M2 = 10_000.0 * NM * NM  # the density unit's area
V_OWN = 120.0 * KT
NORTH = math.pi / 2
TICKS, TIMED_FROM = 6, 3


def _traffic(n_others: int, radius: float, rng: np.random.Generator) -> list[tuple[float, float, float, float]]:
    out = []
    while len(out) < n_others:
        r, b = radius * math.sqrt(rng.uniform()), rng.uniform(-math.pi, math.pi)
        x, y = r * math.cos(b), r * math.sin(b)
        if math.hypot(x, y) < 2 * RHO:
            continue
        out.append((x, y, rng.uniform(-math.pi, math.pi), rng.uniform(100.0, 140.0) * KT))
    return out


def _times(n: int, density: float, seed: int, full: bool) -> list[float]:
    radius = math.sqrt(n / density * AREA_UNIT_M2 / math.pi)
    traffic = _traffic(n - 1, radius, np.random.default_rng(seed))
    cfg = logic_config(MpcSettings(), MAX_TURN_RATE_RAD, "predict", 1.0)
    logic = MpcLogic(1, V_OWN, [Pose(0.0, 200_000.0, NORTH)], cfg, Pose(0.0, 0.0, NORTH))
    saved = mpc_logic.near_neighbours, mpc_logic.clear_of_reference
    if full:  # neither filter: every aircraft predicted
        mpc_logic.near_neighbours = lambda own, tracks, *a, **k: list(tracks)
        mpc_logic.clear_of_reference = lambda ref, t, dt, tracks, radius: [False] * len(tracks)
    out = []
    try:
        for k in range(TICKS):
            t = float(k)
            tracks = [Track(i + 2, t, x + v * t * math.cos(h), y + v * t * math.sin(h), v * math.cos(h),
                            v * math.sin(h), Pose(x + 60_000.0 * math.cos(h), y + 60_000.0 * math.sin(h), h))
                      for i, (x, y, h, v) in enumerate(traffic)]
            own = OwnState(t, 0.0, V_OWN * t, NORTH, V_OWN)  # the own aircraft flies on north
            t0 = time.perf_counter()
            logic.decide(own, tracks)
            if k >= TIMED_FROM:
                out.append(time.perf_counter() - t0)
    finally:
        mpc_logic.near_neighbours, mpc_logic.clear_of_reference = saved
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--counts", default="10,25,50,100,200")
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--density", type=float, default=20.0, help="aircraft per 10,000 NM²")
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/neighbours.json"))
    a = ap.parse_args()
    counts = [int(c) for c in a.counts.split(",")]
    rows = []
    for n in counts:
        row = {"aircraft": n}
        for mode in ("filter", "full"):
            ts = []
            for s in range(a.seeds):  # the same traffic for both modes (seed s)
                ts += _times(n, a.density, s, mode == "full")
            row[mode] = {"median_ms": 1e3 * statistics.median(ts), "p95_ms": 1e3 * float(np.percentile(ts, 95)),
                         "n": len(ts)}
        rows.append(row)
        print(f"{n:4d} aircraft: filter {row['filter']['median_ms']:6.2f} ms, full set {row['full']['median_ms']:6.2f} ms")
    med = [r["filter"]["median_ms"] for r in rows]
    full = [r["full"]["median_ms"] for r in rows]
    out = {"density_per_10000_nm2": a.density, "seeds": a.seeds, "rows": rows,
           "filter_max_over_min": max(med) / min(med), "full_max_over_min": max(full) / min(full),
           "code": code_fingerprint(), "machine": machine()}
    print(f"filter: largest median / smallest {out['filter_max_over_min']:.2f}; "
          f"full set: {out['full_max_over_min']:.2f}")
    from results_store import record

    record(a.out, out, "one MPC agent's decision time against the aircraft count at a fixed density, "
                       "with the neighbour filter and with every aircraft predicted")
    return 0


if __name__ == "__main__":
    sys.exit(main())
