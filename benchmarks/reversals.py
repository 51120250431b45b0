"""Measure: chatter of the issued turn rate per aircraft, with both aircraft equipped (issue 12).

Two counts per aircraft and run:
- full reversals: a sign change between consecutive 1 s commands whose difference is at least 1.9
  times the 2 deg/s limit (+2 to -2 deg/s, or nearly);
- direction changes: the turn rate's change reverses sign between consecutive steps, both changes
  at least 0.5 deg/s (a bank wobble of 3 deg or more at 120 kt): the signature of a period-2 cycle
  of any amplitude, which the turn-rate change limit alone would hide from the first count;
- the longest swing: the longest run of consecutive such reversals with both changes at least
  1 deg/s (3 or more: a period-2 swing, issue 31 item 3).

Flies the 8 all-equipped encounters of each delay with the default MPC (or with the logic
parameters given as JSON) and writes the counts, the largest change of u between steps, HMD and
AFD to benchmarks/results/reversals.json.

Usage: python benchmarks/reversals.py [--delays auto,quick,slow] [--params '{"turn_accel_deg": 0}']
       [--workers 2] [--out benchmarks/results/reversals.json]
"""
from __future__ import annotations

import argparse
import json
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from world.metrics import direction_changes, full_reversals, longest_swing

def fly(job: tuple[float, float, str, dict]) -> dict:
    from daa.runner import run_inprocess
    from world.grid import paper_encounter

    h, v, delay, params = job
    t0 = time.perf_counter()
    res = run_inprocess(paper_encounter(h, v, "all", delay=delay, logic_settings=params))
    return {"encounter": f"{int(h)}/{int(v)}", "delay": delay, "wall_s": round(time.perf_counter() - t0, 1),
            "full_reversals": {str(i): full_reversals(u) for i, u in res.issued.items()},
            "direction_changes": {str(i): direction_changes(u) for i, u in res.issued.items()},
            "longest_swing": {str(i): longest_swing(u) for i, u in res.issued.items()},
            "max_change_deg_s": {str(i): float(np.degrees(np.max(np.abs(np.diff(u))))) for i, u in res.issued.items()},
            "hmd_m": res.metrics.hmd_m, "afd_m": res.metrics.afd_m}


def main() -> None:
    from world.grid import AC2_SPEEDS_KT, RELATIVE_TRACKS_DEG

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--delays", default="auto,quick,slow")
    ap.add_argument("--params", default="{}", help="logic parameters (JSON), e.g. '{\"turn_accel_deg\": 0}'")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/reversals.json"))
    a = ap.parse_args()
    params = json.loads(a.params)
    jobs = [(h, v, d, params) for d in a.delays.split(",") for h in RELATIVE_TRACKS_DEG for v in AC2_SPEEDS_KT]
    rows = []
    with ProcessPoolExecutor(a.workers) as pool:
        for row in pool.map(fly, jobs):
            rows.append(row)
            print(json.dumps(row), flush=True)
    per_run = [max(r[k].values()) for r in rows for k in ("full_reversals",)]
    summary = {
        "runs": len(rows),
        "full_reversals_max_per_aircraft": max(per_run),
        "direction_changes_max_per_aircraft": max(max(r["direction_changes"].values()) for r in rows),
        "direction_changes_total": sum(sum(r["direction_changes"].values()) for r in rows),
        "runs_without_direction_change": sum(1 for r in rows if max(r["direction_changes"].values()) == 0),
        "max_change_deg_s": max(max(r["max_change_deg_s"].values()) for r in rows),
        "longest_swing": max(max(r["longest_swing"].values()) for r in rows),
        "runs_with_a_swing_of_3": sum(1 for r in rows if max(r["longest_swing"].values()) >= 3),
    }
    print(json.dumps(summary))
    from results_store import record

    record(a.out, {"equipage": "all", "params": params, "full_reversal": ">= 1.9 x 2 deg/s",
                   "direction_change": "du reverses, both |du| >= 0.5 deg/s",
                   "swing": "consecutive reversals of du, both |du| >= 1 deg/s", "summary": summary, "runs": rows},
           "chatter of the issued turn rate in the all-equipped deterministic runs (full reversals, direction changes)")


if __name__ == "__main__":
    main()
