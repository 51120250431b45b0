"""One aircraft's flight in one traffic run, tick by tick: where it was, its heading, the turn rate
its logic commanded and the logic's status; to see what a density experiment's figure hides (an
orbit, a failed solve). Writes the trace as JSON and prints every ``--every``-th tick.

    python benchmarks/traffic_trace.py --logic mpc --density 200 --seed 0 --aircraft 10
                                       [--radius-nm 12] [--duration 900] [--out trace.json]
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from daa.runner import run_inprocess  # noqa: E402
from daa.traffic import TrafficRun  # noqa: E402
from world.traffic import traffic_scenario  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--logic", default="mpc")
    ap.add_argument("--density", type=float, required=True)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--aircraft", type=int, required=True)
    ap.add_argument("--radius-nm", type=float, default=12.0)
    ap.add_argument("--duration", type=float, default=900.0)
    ap.add_argument("--every", type=int, default=15)
    ap.add_argument("--out", type=Path, default=Path("trace.json"))
    a = ap.parse_args()
    sc, _ = traffic_scenario(TrafficRun(a.logic, a.density, a.seed, a.radius_nm, a.duration).spec())
    if a.aircraft not in {x.id for x in sc.aircraft}:
        print(f"error: the run has aircraft 1-{len(sc.aircraft)}, not {a.aircraft}", file=sys.stderr)
        return 2
    trace = []

    def on_step(world, decisions):
        d = decisions.get(a.aircraft)
        if d is not None and a.aircraft in world.flying:
            s = world.ac[a.aircraft]
            trace.append({"t": world.t, "x_m": s.x, "y_m": s.y, "track_deg": (90.0 - math.degrees(s.sigma)) % 360.0,
                          "turn_rate_deg_s": math.degrees(d.turn_rate), "status": str(d.info.get("status", ""))})

    res = run_inprocess(sc, on_step=on_step)
    first, last = res.flights[a.aircraft]
    for e in trace[::a.every]:
        print(f"t {e['t']:6.0f}  x {e['x_m'] / 1e3:7.1f} km  y {e['y_m'] / 1e3:7.1f} km  track {e['track_deg']:6.1f}  "
              f"u {e['turn_rate_deg_s']:6.2f} deg/s  {e['status']}")
    afd = res.metrics.afd_by_aircraft[a.aircraft]
    print(f"aircraft {a.aircraft}: samples {first}-{last}, AFD {afd:.0f} m; written {a.out}")
    a.out.write_text(json.dumps({"scenario": sc.name, "aircraft": a.aircraft, "flight": [first, last],
                                 "afd_m": afd, "trace": trace}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
