"""The decision time of every logic, on the same encounters in one process: median, p95 and largest
time of one ``decide`` (the time each logic reports with its command, ``Decision.info["solve_time_s"]``),
and each median as a ratio to the fastest logic's: single timings scatter here by up to 2x between
hours, and only ratios within one run compare.

The eight encounters of the paper's grid, deterministic, auto delay, AC2 equipped (the partial
row), 600 s each; every logic of ``--logics`` flies each encounter in turn (interleaved).

    python benchmarks/bench_decisions.py [--logics mvp,bands,bands-buffered,acasxu,acasxu-coordinated,mpc,mpc-paper]
                                         [--out benchmarks/results/decisions.json]
"""
from __future__ import annotations

import argparse
import itertools
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bus_schemas.logics import preset  # noqa: E402
from daa.runner import run_inprocess  # noqa: E402
from world.grid import AC2_SPEEDS_KT, RELATIVE_TRACKS_DEG, paper_encounter  # noqa: E402
from world.provenance import code_fingerprint, machine  # noqa: E402

DEFAULT_LOGICS = "mvp,bands,bands-buffered,acasxu,acasxu-coordinated,mpc,mpc-paper"


def _pct(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q * len(xs)))]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--logics", default=DEFAULT_LOGICS)
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/decisions.json"))
    a = ap.parse_args()
    code, t0 = code_fingerprint(), time.time()
    logics = [s for s in a.logics.split(",") if s]
    times: dict[str, list[float]] = {lg: [] for lg in logics}
    for track, speed in itertools.product(RELATIVE_TRACKS_DEG, AC2_SPEEDS_KT):
        for lg in logics:  # interleaved: every logic on this encounter before the next encounter
            p = preset(lg)
            sc = paper_encounter(track, speed, "partial", logic=p.logic, policy=p.resolved_policy(),
                                 logic_settings=p.resolved_settings().as_wire())
            r = run_inprocess(sc)
            times[lg] += [float(x) for x in r.solve_times[2]]
            print(f"{track:5.0f} {speed:5.0f} {lg:22s} {len(r.solve_times[2])} decisions", flush=True)
    out = {}
    for lg, xs in times.items():
        if not xs or max(xs) <= 0.0:
            out[lg] = {"decisions": len(xs), "error": "no decision time reported"}
            continue
        out[lg] = {"decisions": len(xs), "median_ms": 1e3 * statistics.median(xs), "p95_ms": 1e3 * _pct(xs, 0.95),
                   "max_ms": 1e3 * max(xs)}
    fastest = min(v["median_ms"] for v in out.values() if "median_ms" in v)
    for v in out.values():
        if "median_ms" in v:
            v["median_over_fastest"] = v["median_ms"] / fastest
    result = {"code": code, "machine": machine(), "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(t0)),
              "wall_s": time.time() - t0, "encounters": "paper grid, 8 encounters, partial, auto delay, 600 s",
              "logics": out}
    print(f"\n{'logic':22s} {'median ms':>10s} {'p95 ms':>8s} {'max ms':>8s} {'x fastest':>9s}")
    for lg, v in out.items():
        if "median_ms" in v:
            print(f"{lg:22s} {v['median_ms']:10.3f} {v['p95_ms']:8.3f} {v['max_ms']:8.2f} {v['median_over_fastest']:9.1f}")
        else:
            print(f"{lg:22s} {v['error']}")
    from results_store import record

    record(a.out, result, "every logic's decision time on the same encounters, in one process")
    print(f"written: {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
