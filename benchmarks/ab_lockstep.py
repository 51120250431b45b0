"""Benchmark: lock-step overhead of this checkout against an older revision, interleaved in one run.

The machines are noisy (the same 10-agent figure moves by 30 % between runs minutes apart), so a
change to the transport is judged by a ratio measured here: the baseline revision is checked out
in a git worktree, and both run `bench_distributed.lockstep_overhead` (route-following agents on
the circle encounter, 2 and 10 agents) alternately, --reps times each. Reports the median over the
repetitions of each per-run median overhead, and the ratio new / baseline.

Usage: python benchmarks/ab_lockstep.py --baseline REV [--reps 3] [--seconds 60] [--out FILE]
Writes benchmarks/results/ab_lockstep.json by default.
"""
from __future__ import annotations

import os
import platform
import statistics
import time
from pathlib import Path

from ab_common import ab_parser, child_result, interleaved, revisions, write_json

_ONE = """
import json, os, sys
root = sys.argv[1]
sys.path[:0] = [root + "/benchmarks", root]
os.chdir(root)
import bench_distributed as b
r = {n: b.lockstep_overhead(n, False, float(sys.argv[2]))["overhead_median_ms"] for n in (2, 10)}
print("RESULT " + json.dumps(r))
"""


def one_run(root: Path, seconds: float) -> dict[str, float]:
    """Both agent counts on the code at ``root`` (its agents are started from there too)."""
    r = child_result(_ONE, root, str(seconds))
    r["load_avg_1min"] = os.getloadavg()[0]
    return r


def main() -> None:
    ap = ab_parser(__doc__, "ab_lockstep.json", reps=3)
    ap.add_argument("--seconds", type=float, default=60.0, help="simulated seconds of each run")
    a = ap.parse_args()
    base_rev, new_rev = revisions(a.baseline)
    runs = interleaved(base_rev, a.reps, lambda root: one_run(root, a.seconds),
                       lambda rep, name, r: print(f"rep {rep + 1} {name:8s}: 2 agents {r['2']:6.2f} ms, "
                                                  f"10 agents {r['10']:6.2f} ms", flush=True))
    med = {name: {n: statistics.median(r[n] for r in rs) for n in ("2", "10")} for name, rs in runs.items()}
    out = {"date": time.strftime("%Y-%m-%d"), "machine": {"python": platform.python_version(), "cores": os.cpu_count()},
           "what": "lock-step overhead per tick (tick time minus slowest solve; route following: no solve), "
                   "median over ticks of one run; median over repetitions below",
           "baseline": base_rev, "new": new_rev, "reps": a.reps, "seconds": a.seconds, "runs": runs,
           "median_overhead_ms": med,
           "ratio_new_over_baseline": {n: med["new"][n] / med["baseline"][n] for n in ("2", "10")}}
    for n in ("2", "10"):
        print(f"{n:>2} agents: baseline {med['baseline'][n]:.2f} ms, new {med['new'][n]:.2f} ms, "
              f"ratio {out['ratio_new_over_baseline'][n]:.2f}")
    write_json(a.out, out)


if __name__ == "__main__":
    main()
