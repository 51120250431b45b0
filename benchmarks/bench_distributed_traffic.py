"""Random traffic distributed as one ``daa-agent`` process per aircraft (Zenoh on localhost), lock-step:
does a run of ``--count`` aircraft (the mean number in the airspace; every flight of the run has its
own process from the start, the ones entering later included) complete with no command missed, and
what does a tick take?

The scenario is ``daa traffic``'s generator (``world.traffic``) at ``--density`` in the airspace
whose area holds ``--count`` on average. Writes ``benchmarks/results/distributed_traffic.json``.
Timing on a noisy shared 2-core machine: the load average is recorded beside the figures.

    python benchmarks/bench_distributed_traffic.py [--count 50] [--density 200] [--duration 60]
                                                   [--logic mpc] [--out FILE]
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench_distributed import WARMUP_S, cpu_per_tick, print_cpu, run_distributed  # noqa: E402
from bus_schemas.zenoh_bus import DEFAULT_LEASE_MS  # noqa: E402
from daa.table import table_logic  # noqa: E402
from results_store import record  # noqa: E402
from world.provenance import machine  # noqa: E402
from world.traffic import DENSITY_AREA_NM2, TrafficSpec, traffic_scenario  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--count", type=int, default=50)
    ap.add_argument("--density", type=float, default=200.0)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--logic", default="mpc")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--clock", choices=("lockstep", "realtime"), default="lockstep",
                    help="lock-step (the world waits for every command) or real time at 1 Hz (a late command is missed)")
    ap.add_argument("--lease-ms", type=int, default=DEFAULT_LEASE_MS,
                    help="zenoh link lease of the world and every agent (a host with more processes than cores "
                         "can leave one unscheduled for longer than the default)")
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "distributed_traffic.json")
    a = ap.parse_args()
    p = table_logic(a.logic)
    radius_nm = math.sqrt(a.count * DENSITY_AREA_NM2 / (math.pi * a.density))
    sc, drawn = traffic_scenario(TrafficSpec(a.density, a.seed, radius_nm, a.duration, logic=p.logic,
                                             logic_settings=p.settings or None, policy=p.resolved_policy()))
    print(f"{len(sc.aircraft)} flights ({drawn['entered_at_start']} at the start) in a {radius_nm:.1f} NM airspace; "
          "starting one agent process each", flush=True)
    dw, res, wall, load = run_distributed(sc, a.clock, deadline_s=60.0, lease_ms=a.lease_ms)
    ticks = np.asarray(dw.tick_wall_s)
    s = dw.summary(res, wall)
    d = s["distributed"]
    flying = [sum(1 for f, last in res.flights.values() if f <= k < last) for k in range(len(ticks))]  # flown at tick k
    out = {"logic": a.logic, "density": a.density, "mean_count": a.count, "radius_nm": radius_nm, "seed": a.seed,
           "duration_s": a.duration, "clock": a.clock, "lease_ms": a.lease_ms, "agents": len(sc.aircraft), "at_start": drawn["entered_at_start"],
           "flying_per_tick": {"min": int(min(flying)), "max": int(max(flying)), "mean": float(np.mean(flying))},
           "status": s["status"], "degraded": s["degraded"], "run_status": d["status"],
           "commands_missed_live": d["commands_missed_live"], "commands_late": d["commands_late"],
           "missed_after_warmup": sum(1 for e in res.events if e["kind"] == "command_missed" and e["t"] >= WARMUP_S),
           # when they were missed: per 10 s of the run (a start that settles late shows in the first bins)
           "missed_per_10s": [sum(1 for e in res.events if e["kind"] == "command_missed" and b <= e["t"] < b + 10.0)
                              for b in np.arange(0.0, a.duration, 10.0)],
           "warmup_s": WARMUP_S, "overruns": dw.overruns,
           "tick_median_ms": 1e3 * float(np.median(ticks)), "tick_p95_ms": 1e3 * float(np.percentile(ticks, 95)),
           "tick_max_ms": 1e3 * float(ticks.max()), "run_wall_s": wall, "ready_after_s": d["ready_after_s"],
           "load_avg_1min": load,
           "cpu_ms_per_tick": cpu_per_tick(dw, len(sc.aircraft), ticks.size),
           "traffic": {k: res.traffic[k] for k in ("conflicts", "ldwc", "rho_losses", "nmac")},
           "machine": machine()}
    record(a.out, out, "random traffic, one daa-agent process per aircraft, lock-step over Zenoh")
    print(f"{out['agents']} agents, {out['flying_per_tick']['mean']:.1f} flying a tick on average: "
          f"{out['run_status']}, missed {out['commands_missed_live']}, late {out['commands_late']}; tick "
          f"{out['tick_median_ms']:.0f} ms median, {out['tick_p95_ms']:.0f} p95; all ready after "
          f"{out['ready_after_s']:.0f} s; written {a.out}", flush=True)
    print_cpu(out["cpu_ms_per_tick"])
    ok = out["run_status"] == "completed" and (out["commands_missed_live"] == 0 if a.clock == "lockstep"
                                               else out["missed_after_warmup"] == 0 and dw.overruns == 0)
    if a.clock == "realtime":
        print(f"real time: {out['missed_after_warmup']} commands missed after {WARMUP_S:.0f} s of warm-up "
              f"(per 10 s: {out['missed_per_10s']}), "
              f"{dw.overruns} overruns -> {'keeps' if ok else 'does not keep'} real time at 1 Hz", flush=True)
    return 0 if ok else 3


if __name__ == "__main__":
    sys.exit(main())
