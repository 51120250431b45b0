"""Benchmark: the codec of this checkout against an older revision's, interleaved in one run, on the
messages an agent handles every tick: an ``Intent`` with a 121-point plan (encoded by its sender,
decoded by each neighbour) and a 10-aircraft ``Percept``.

Each side builds the same messages with its own ``bus_schemas`` (a fresh process per message and
repetition, ``--reps`` each, alternately) and times ``codec.encode`` and ``codec.decode`` per call;
medians over repetitions, and the ratios new / baseline.

Usage: python benchmarks/ab_codec.py --baseline REV [--reps 5] [--out FILE]
Writes benchmarks/results/ab_codec.json by default.
"""
from __future__ import annotations

import os
import platform
import statistics
import time
from pathlib import Path

from ab_common import ab_parser, child_result, interleaved, revisions, write_json

_ONE = """
import json, sys, time
sys.path.insert(0, sys.argv[1])
import numpy as np
from bus_schemas import codec, messages as m
n = int(sys.argv[2])
# one numpy reduction first, as every agent and world process has run many: in a process that has
# run none, pure-Python code timed here 1.2-1.5x faster than after one (seen on the Percept, whose
# path did not change), which made the older tree (no numpy on its decode path) look faster
np.zeros((4, 2)).min()
plan = m.Plan(120.0, 1.0, [(100.0 + 61.7 * k, -9000.0 + 3.1 * k * k / 100) for k in range(121)])
intent = m.Intent("dist", 3, 120.0, 61.73, [m.Waypoint(18000.0, 9000.0, 0.5)], 0, plan, [0.01] * 12)
state = m.AircraftState("dist", 3, 120.0, 1500.0, -200.0, 2438.4, 1.2, 61.73, 0.0)
obs = [m.Observation("dist", 3, j, 120.0, 100.0 * j, -50.0 * j, 2438.4, 60.0, -5.0) for j in range(1, 11) if j != 3]
percept = m.Percept("dist", 3, 120.0, state, obs)
intent = codec.decode(codec.encode(intent))  # as a sender holds it after its own round trip
out = {}
for name, msg in (("Intent", intent), ("Percept", percept)):
    if name != sys.argv[3]:
        continue
    data = codec.encode(msg)
    for what, fn, arg in (("encode", codec.encode, msg), ("decode", codec.decode, data)):
        fn(arg)
        t = time.perf_counter()
        for _ in range(n):
            fn(arg)
        out[f"{name} {what}"] = (time.perf_counter() - t) / n * 1e6
    out[f"{name} bytes"] = len(data)
print("RESULT " + json.dumps(out))
"""


def main() -> None:
    ap = ab_parser(__doc__, "ab_codec.json", reps=5)
    ap.add_argument("--n", type=int, default=3000, help="calls per timing")
    a = ap.parse_args()
    base_rev, new_rev = revisions(a.baseline)

    def one(root: Path) -> dict:  # one fresh process per message: what ran before in a process moved
        out = {}                    # the next message's timing by up to 1.5x here
        for name in ("Intent", "Percept"):
            out.update(child_result(_ONE, root, str(a.n), name, env={**os.environ, "PYTHONPATH": str(root)}))
        return out

    runs = interleaved(base_rev, a.reps, one,
                       lambda rep, name, r: print(f"rep {rep + 1} {name:8s}: " + ", ".join(
                           f"{k} {v:.1f}" for k, v in r.items() if not k.endswith("bytes")) + " us", flush=True))
    keys = [k for k in runs["new"][0] if not k.endswith("bytes")]
    med = {name: {k: statistics.median(r[k] for r in rs) for k in keys} for name, rs in runs.items()}
    ratio = {k: med["new"][k] / med["baseline"][k] for k in keys}
    out = {"date": time.strftime("%Y-%m-%d"), "machine": {"python": platform.python_version(), "cores": os.cpu_count()},
           "what": "microseconds per codec.encode / codec.decode call, fresh process per repetition",
           "baseline": base_rev, "new": new_rev, "reps": a.reps, "n": a.n, "runs": runs,
           "bytes": {name: {k: rs[0][k] for k in rs[0] if k.endswith("bytes")} for name, rs in runs.items()},
           "median_us": med, "ratio_new_over_baseline": ratio}
    for k in keys:
        print(f"{k:16s}: baseline {med['baseline'][k]:7.1f} us, new {med['new'][k]:7.1f} us, ratio {ratio[k]:.2f}")
    write_json(a.out, out)


if __name__ == "__main__":
    main()
