"""Benchmark: a sample of the table's runs on this checkout against an older revision, interleaved,
as a ratio of wall times: what a sweep of this code would take at the hour the baseline's was timed.

A sweep's wall time moves by 2x and more between sittings of the same machine (the ACAS Xu runs,
whose code did not change, took 237 s in `table-2026-12-21` and 616 s in `table-2026-12-24`), so a
sweep on new code is judged by the ratio of its runs' wall times to the baseline's, measured here
in one sitting. The sample: seed 0 of every encounter of four rows (one-equipped with a fixed delay,
both with sensor errors and a 4 s delay, one-equipped with sensor errors and 12 s, both with
lognormal delays), both logics; the baseline's worktree and this checkout fly it in alternating
blocks of a quarter, each in a fresh process whose kernels are warmed by one run first. Reports per
logic the summed wall time of each and the ratio new / baseline.

Usage: python benchmarks/ab_sweep.py --baseline REV [--reps 1] [--out FILE]
Writes benchmarks/results/ab_sweep.json by default.
"""
from __future__ import annotations

import json
from pathlib import Path

from ab_common import ab_parser, child_result, interleaved, revisions, write_json

ROWS = ("auto", False, "partial"), ("quick", True, "all"), ("slow", True, "partial"), ("stoch", False, "all")
LOGICS = ("mpc", "acasxu")
BLOCKS = 4

CHILD = r"""
import json, sys
sys.path.insert(0, sys.argv[1])
from daa.table import run_one, specs_for
rows = [tuple(r) for r in json.loads(sys.argv[2])]
specs = specs_for(rows, json.loads(sys.argv[3]), seeds_stochastic=1)
block, blocks = int(sys.argv[4]), int(sys.argv[5])
mine = specs[block::blocks]
run_one(mine[0])  # warm: compile or load the fast path's loops, read the networks
out = []
for s in mine:
    r = run_one(s)
    out.append([s.logic, s.delay, s.sensor_errors, s.equipage, s.rel_track, s.speed_kt, r["wall_s"], r["afd_m"]])
print("RESULT " + json.dumps(out))
"""


def main() -> None:
    ap = ab_parser(__doc__, "ab_sweep.json", reps=1)
    a = ap.parse_args()
    base, new = revisions(a.baseline)
    block = {"i": 0}

    def one(root: Path) -> list:
        return child_result(CHILD, root, json.dumps(ROWS), json.dumps(LOGICS), str(block["i"]), str(BLOCKS))

    results: dict[str, list] = {"baseline": [], "new": []}
    for b in range(BLOCKS * a.reps):
        block["i"] = b % BLOCKS
        runs = interleaved(a.baseline, 1, one, lambda rep, name, r: print(f"block {b}: {name} {len(r)} runs"))
        for name in results:
            results[name] += runs[name][0]
    summary = {}
    for lg in LOGICS:
        sb = sum(r[6] for r in results["baseline"] if r[0] == lg)
        sn = sum(r[6] for r in results["new"] if r[0] == lg)
        summary[lg] = {"runs": sum(r[0] == lg for r in results["new"]), "baseline_wall_s": sb, "new_wall_s": sn,
                       "new_over_baseline": sn / sb}
        print(f"{lg}: baseline {sb:.1f} s, new {sn:.1f} s, new / baseline {sn / sb:.2f}")
    write_json(a.out, {"what": "a sample of the table's runs on two code versions, interleaved: wall-time ratio",
                       "baseline": base, "new": new, "rows": [list(r) for r in ROWS], "seed": 0,
                       "summary": summary, "runs": results})


if __name__ == "__main__":
    main()
