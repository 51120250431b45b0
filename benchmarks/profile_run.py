"""Where a table run's time goes: one run profiled, its time split by the part of the system spent in.

Each run is flown once unprofiled (its wall time and the solve time its agents report) and once
under cProfile, whose own time per function is summed by where the function lives: the MPC's QP
solver (agent/sqp*.py, daqp), the neighbours' predictions (agent/prediction.py, agent/dubins.py,
agent/passing_side.py), the rest of the agent (the logic's reference, the estimator, the agent core),
the bus and codec (bus_schemas), the world (world/), and everything else (NumPy, the interpreter).
cProfile charges every Python call, so the Python-heavy parts weigh more under it than they do
unprofiled: the split says where to look, the unprofiled wall and solve times say how much there is.

    python benchmarks/profile_run.py [--runs mpc/quick/sens/all/90/120/3,mpc/stoch/nosens/partial/45/120/9]
                                     [--out benchmarks/results/profile_run.json]
"""
from __future__ import annotations

import argparse
import cProfile
import pstats
import sys
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from daa.table import RunSpec, run_one  # noqa: E402
from world.provenance import code_fingerprint, machine  # noqa: E402

DEFAULT_RUNS = "mpc/quick/sens/all/90/120/3,mpc/stoch/nosens/partial/45/120/9,acasxu/quick/sens/all/90/120/3"
PARTS = (("solver", ("agent/sqp", "daqp")),
         ("predictions", ("agent/prediction.py", "agent/dubins.py", "agent/passing_side.py", "agent/neighbours.py")),
         ("agent, other", ("agent/",)),
         ("bus and codec", ("bus_schemas/",)),
         ("world", ("world/",)))


def _part(filename: str) -> str:
    f = filename.replace("\\", "/")
    for name, marks in PARTS:
        if any(m in f for m in marks):
            return name
    return "numpy, interpreter, other"


def _spec(text: str) -> RunSpec:
    logic, delay, sens, eq, track, speed, seed = text.split("/")
    return RunSpec(logic, delay, sens == "sens", eq, float(track), float(speed), int(seed),
                   solver="sqp" if logic == "mpc" else None)


def profile(spec: RunSpec) -> dict:
    run_one(spec)  # compiles or loads the fast path's loops, reads the networks: not the run's cost
    plain = run_one(spec)
    pr = cProfile.Profile()
    pr.enable()
    run_one(spec)
    pr.disable()
    split: dict[str, float] = defaultdict(float)
    total = 0.0
    for (filename, _, _), (_, _, tottime, _, _) in pstats.Stats(pr).stats.items():
        split[_part(filename)] += tottime
        total += tottime
    solve = sum(v.get("total", 0.0) for v in plain["solve_time_s"].values())
    return {"run": plain["key"].split("|code=")[0], "wall_s": plain["wall_s"], "reported_solve_s": solve,
            "reported_solve_share": solve / plain["wall_s"], "profiled_total_s": total,
            "profiled_split": {k: {"s": v, "share": v / total} for k, v in sorted(split.items(), key=lambda kv: -kv[1])}}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", default=DEFAULT_RUNS)
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/profile_run.json"))
    a = ap.parse_args()
    rows = []
    for text in a.runs.split(","):
        r = profile(_spec(text))
        rows.append(r)
        print(f"{text}: wall {r['wall_s']:.2f} s, solve reported {r['reported_solve_s']:.2f} s "
              f"({100 * r['reported_solve_share']:.0f} %)")
        for k, v in r["profiled_split"].items():
            print(f"    {k:28s} {100 * v['share']:5.1f} %")
    out = {"runs": rows, "code": code_fingerprint(), "machine": machine()}
    from results_store import record

    record(a.out, out, "where a table run's time goes: wall and reported solve time, and the profiled split by part")
    return 0


if __name__ == "__main__":
    sys.exit(main())
