"""Measure: full reversals of the issued turn rate per aircraft (chatter, issue 12).

A full reversal is a sign change between consecutive 1 s commands whose difference is at least 1.9
times the 2 deg/s limit (+2 to -2 deg/s, or nearly). Flies the 8 all-equipped encounters of one
delay (default quick) with the default MPC and writes the counts per aircraft, with HMD and AFD, to
benchmarks/results/reversals.json. A measurement, not a test: the logic does not meet 0-1 yet.

Usage: python benchmarks/reversals.py [--delay quick] [--out benchmarks/results/reversals.json]
"""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from daa.runner import run_inprocess
from world.grid import AC2_SPEEDS_KT, RELATIVE_TRACKS_DEG, paper_encounter

UMAX = math.radians(2.0)  # the turn-rate limit (paper §IV)
FULL = 1.9  # a reversal of at least 1.9 x UMAX counts as full


def reversals(u) -> int:
    u = np.asarray(u, dtype=float)
    return int(np.sum((u[:-1] * u[1:] < 0) & (np.abs(np.diff(u)) >= FULL * UMAX)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--delay", default="quick")
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/reversals.json"))
    a = ap.parse_args()
    rows = []
    for h in RELATIVE_TRACKS_DEG:
        for v in AC2_SPEEDS_KT:
            res = run_inprocess(paper_encounter(h, v, "all", delay=a.delay))
            row = {"encounter": f"{int(h)}/{int(v)}", "reversals": {str(i): reversals(u) for i, u in res.issued.items()},
                   "hmd_m": res.metrics.hmd_m, "afd_m": res.metrics.afd_m}
            rows.append(row)
            print(json.dumps(row), flush=True)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps({"delay": a.delay, "equipage": "all", "full_reversal": f">= {FULL} x 2 deg/s",
                                 "runs": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main()
