"""Benchmark: CPU time of in-process runs (what a sweep worker spends) of this checkout against an
older revision, interleaved in one run.

The machines are noisy (a run's wall time moves by 50 % between repetitions minutes apart), so a
change to the per-step code is judged by a ratio measured here: the baseline revision is checked
out in a git worktree (its compiled loops warmed first), and both fly the same four encounters
(two deterministic, two with sensor errors and lognormal delays) alternately, --reps times each,
in fresh processes. Reports each encounter's CPU seconds (``time.process_time``), the median over
repetitions of the four's sum, the ratio new / baseline, and whether the two fly the same
trajectories (``trajectory_digest``).

``--traffic N``: instead, one random-traffic run (``world.traffic``, density 200 per 10,000 NM², seed
0, 60 s) in the airspace that holds N aircraft on average: the per-tick cost of many neighbours.

Usage: python benchmarks/ab_inprocess.py --baseline REV [--reps 3] [--traffic N] [--out FILE]
Writes benchmarks/results/ab_inprocess.json by default.
"""
from __future__ import annotations

import json
import os
import platform
import statistics
import time
from pathlib import Path

from ab_common import ab_parser, child_result, interleaved, revisions, write_json

CASES = [  # (relative track deg, AC2 speed kt, equipage, paper_encounter keywords)
    (90.0, 120.0, "partial", {"delay": "auto"}),
    (45.0, 120.0, "all", {"delay": "slow"}),
    (45.0, 120.0, "all", {"delay": "stoch", "sensor_errors": True, "seed": 2}),
    (135.0, 60.0, "partial", {"delay": "stoch", "sensor_errors": True, "seed": 4}),
]

_ONE = """
import json, sys, time
sys.path.insert(0, sys.argv[1])
from agent.sqp import warm_up_kernels
warm_up_kernels()
from daa.runner import run_inprocess
from world.grid import paper_encounter
from world.session import trajectory_digest
out = []
cases = json.loads(sys.argv[2])
if cases and cases[0][0] == "traffic":
    import math
    from daa.table import table_logic
    from world.traffic import DENSITY_AREA_NM2, TrafficSpec, traffic_scenario
    p = table_logic("mpc")
    scs = [traffic_scenario(TrafficSpec(d, seed, math.sqrt(n * DENSITY_AREA_NM2 / (math.pi * d)), dur, logic=p.logic,
                                        logic_settings=p.settings or None, policy=p.resolved_policy()))[0]
           for _, n, d, seed, dur in cases]
else:
    scs = [paper_encounter(h, v, eq, **kw) for h, v, eq, kw in cases]
for sc in scs:
    t = time.process_time()
    res = run_inprocess(sc)
    out.append({"cpu_s": time.process_time() - t, "digest": trajectory_digest(res), "afd_m": res.metrics.afd_m})
print("RESULT " + json.dumps(out))
"""


def one_run(root: Path) -> list[dict]:
    return child_result(_ONE, root, json.dumps(_cases), env={**os.environ, "PYTHONPATH": str(root)})


_cases = CASES


def main() -> None:
    global _cases
    ap = ab_parser(__doc__, "ab_inprocess.json", reps=3)
    ap.add_argument("--traffic", type=int, default=None, metavar="N",
                    help="one traffic run of N aircraft on average (density 200, seed 0, 60 s) instead of the encounters")
    a = ap.parse_args()
    if a.traffic is not None:
        _cases = [("traffic", a.traffic, 200.0, 0, 60.0)]
    base_rev, new_rev = revisions(a.baseline)
    runs = interleaved(base_rev, a.reps, one_run,
                       lambda rep, name, r: print(f"rep {rep + 1} {name:8s}: CPU " + " ".join(f"{x['cpu_s']:5.2f}" for x in r)
                                                  + f" s, sum {sum(x['cpu_s'] for x in r):6.2f} s", flush=True))
    sums = {name: statistics.median(sum(x["cpu_s"] for x in r) for r in rs) for name, rs in runs.items()}
    same = [runs["baseline"][0][i]["digest"] == runs["new"][0][i]["digest"] for i in range(len(_cases))]
    out = {"date": time.strftime("%Y-%m-%d"), "machine": {"python": platform.python_version(), "cores": os.cpu_count()},
           "what": "CPU seconds of in-process runs (time.process_time), fresh process per repetition",
           "cases": _cases, "baseline": base_rev, "new": new_rev, "reps": a.reps, "runs": runs,
           "median_sum_cpu_s": sums, "ratio_new_over_baseline": sums["new"] / sums["baseline"],
           "same_trajectories": same}
    print(f"median CPU of the {len(_cases)}: baseline {sums['baseline']:.2f} s, new {sums['new']:.2f} s, ratio "
          f"{out['ratio_new_over_baseline']:.2f}; same trajectories: {same}")
    write_json(a.out, out)


if __name__ == "__main__":
    main()
