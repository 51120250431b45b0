"""Benchmark: the distributed runtime (daa-world + one daa-agent process per aircraft, Zenoh on localhost).

1. Lock-step overhead per tick with 2 and with 10 agents: the world's tick time (tick published ->
   every command in) minus the slowest agent's solve time that tick, on the circle encounter
   (world.grid.circle_encounter, 15 km, 120 kt), with unequipped agents (route following: the solve
   time is ~0, so this is the transport and bookkeeping alone) and with MPC agents.
   Beside each route-following figure, the transport's floor: the same pattern of messages with
   no work at all (``transport_floor``: n echo processes, each answering a message of a route
   follower's percept size with one of its intent's and one of its command's, sizes taken from the
   encounter's own messages (``message_sizes``), through the same ZenohBus and its inline
   subscriptions), so the share of the overhead that is ours can be told from Zenoh's and the
   machine's.
2. Real time at 1 Hz: the real-time clock at speed factor 1 on the circle encounter with N MPC
   agents, N = 2, 4, 6, ... (--ns); N keeps real time when, after a warm-up (the first solves build the
   NLPs), no agent misses a tick (its command for t arrived before t + 1 s). Reports the largest N.

Writes benchmarks/results/distributed.json (or --out). Timing only, on a noisy shared 2-core
machine: the load average at each run is recorded beside its figures.
Usage: python benchmarks/bench_distributed.py [--out FILE] [--lockstep-s 60] [--realtime-s 60]
       [--ns 2,4,6,8,10,12,14,16,20,24] [--skip-realtime]
"""
from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agent.sqp import warm_up_kernels  # noqa: E402
from bus_schemas.zenoh_bus import DEFAULT_LEASE_MS, ZenohBus  # noqa: E402
from tests.dist_util import free_port  # noqa: E402
from world.grid import circle_encounter  # noqa: E402
from world.session import DistributedWorld  # noqa: E402
from world.provenance import machine  # noqa: E402

WARMUP_S = 10.0
_RUNS = 0  # runs started by this process


def run_distributed(sc, clock: str, speed_factor: float = 1.0, deadline_s: float = 60.0,
                    lease_ms: int = DEFAULT_LEASE_MS, ready_timeout_s: float = 300.0):
    # a run id of its own: the agents of the run before may still be exiting, and reconnect to this
    # router if it got their port; under the same id their tokens would come and go as this run's agents
    global _RUNS
    _RUNS += 1
    # the MPC's compiled loops into Numba's on-disk cache first: on a fresh checkout every agent would
    # compile them itself, dozens of compilers at once on two cores (minutes before any is ready)
    warm_up_kernels()
    port, run = free_port(), f"bench{os.getpid()}-{_RUNS}"
    bus = ZenohBus(mode="router", listen=[f"tcp/127.0.0.1:{port}"], lease_ms=lease_ms)
    dw = DistributedWorld(bus, sc, run, clock=clock, deadline_s=deadline_s, speed_factor=speed_factor)
    logdir = Path(os.environ.get("DAA_BENCH_LOGS", "/tmp/daa-bench-logs"))
    logdir.mkdir(parents=True, exist_ok=True)
    procs = [subprocess.Popen([sys.executable, "-m", "agent.main", "--id", str(a.id), "--connect",
                               f"tcp/127.0.0.1:{port}", "--run", run, "--lease-ms", str(lease_ms), "-v"], cwd=ROOT,
                              stdout=open(logdir / f"{sc.name}-{clock}-agent{a.id}.log", "w"), stderr=subprocess.STDOUT)
             for a in sc.aircraft]
    try:
        if not dw.wait_for_agents(ready_timeout_s):
            raise RuntimeError(f"agents missing: {dw.missing_agents()}")
        load = os.getloadavg()[0]
        pids = [os.getpid()] + [p.pid for p in procs]
        th0 = [_thread_cpu_s(pid) for pid in pids]
        t0 = time.perf_counter()
        res = dw.run()
        wall = time.perf_counter() - t0
        dw.thread_cpu_s = [_diff(a, b) for a, b in zip(th0, [_thread_cpu_s(pid) for pid in pids])]  # world, agents
    finally:
        dw.close("stop")
        bus.close()
        for p in procs:
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
    return dw, res, wall, load


def cpu_per_tick(dw, n_agents: int, n_ticks: int) -> dict:
    """What the two cores spent on a tick of ``run_distributed``'s run, by process and thread kind (ms)."""
    c = dw.thread_cpu_s  # world, then the agents
    return {"world": {k: 1e3 * v / n_ticks for k, v in c[0].items()},
            "agent_mean": {k: 1e3 * sum(a[k] for a in c[1:]) / n_agents / n_ticks for k in ("python", "zenoh")},
            "all_processes": 1e3 * sum(sum(a.values()) for a in c) / n_ticks}


def print_cpu(c: dict) -> None:
    print(f"  CPU a tick: {c['all_processes']:.1f} ms in all; world {c['world']['python']:.2f} Python + "
          f"{c['world']['zenoh']:.2f} Zenoh, each agent {c['agent_mean']['python']:.2f} + {c['agent_mean']['zenoh']:.2f}",
          flush=True)


def lockstep_overhead(n: int, equipped: bool, duration: float) -> dict:
    sc = circle_encounter(n, duration=duration, equipped=equipped, name=f"bench-circle{n}")
    dw, res, wall, load = run_distributed(sc, "lockstep")
    ticks = np.asarray(dw.tick_wall_s)
    solves = np.array([res.solve_times[i] for i in sorted(res.solve_times)])  # (n, T): no misses in lock-step
    assert solves.shape == (n, ticks.size), "a command was missed"
    over = ticks - solves.max(axis=0)
    row = {"agents": n, "logic": "mpc" if equipped else "none (route following)", "ticks": int(ticks.size),
           "tick_median_ms": 1e3 * float(np.median(ticks)), "tick_p95_ms": 1e3 * float(np.percentile(ticks, 95)),
           "max_solve_median_ms": 1e3 * float(np.median(solves.max(axis=0))),
           "overhead_median_ms": 1e3 * float(np.median(over)), "overhead_p95_ms": 1e3 * float(np.percentile(over, 95)),
           "overhead_mean_ms": 1e3 * float(over.mean()), "run_wall_s": wall, "load_avg_1min": load,
           "cpu_ms_per_tick": cpu_per_tick(dw, n, ticks.size), "hmd_m": float(res.metrics.hmd_m)}
    print(f"lock-step {n:2d} agents, {row['logic']:22s}: tick {row['tick_median_ms']:7.1f} ms median, "
          f"overhead {row['overhead_median_ms']:6.1f} ms median / {row['overhead_p95_ms']:6.1f} ms p95 "
          f"(load {load:.1f})", flush=True)
    print_cpu(row["cpu_ms_per_tick"])
    return row


_ECHO = """
import sys, threading, time
sys.path.insert(0, sys.argv[3])
from collections import deque
from bus_schemas.zenoh_bus import ZenohBus
bus, i = ZenohBus(mode="client", connect=[sys.argv[1]]), int(sys.argv[2])
q, cv = deque(), threading.Condition()
def on_percept(key, payload):  # as an agent: straight to a worker thread
    with cv:
        q.append(payload)
        cv.notify()
bus.subscribe(f"echo/p/{i}", on_percept, inline=True)
bus.declare_token(f"echo/alive/{i}")
while True:
    with cv:
        while not q:
            cv.wait()
        p = q.popleft()
    bus.publish(f"echo/i/{i}", bytes(int(sys.argv[4])))  # an intent's size, then a command's
    bus.publish(f"echo/c/{i}", p[:8] + bytes(int(sys.argv[5]) - 8))
"""


def message_sizes(n: int) -> dict[str, int]:
    """Encoded sizes of a route follower's percept, intent and command in the n-aircraft circle."""
    from agent.core import AgentCore
    from bus_schemas import codec
    from world.engine import World

    w = World(circle_encounter(n, duration=60.0, equipped=False))
    p = w.percept(1)
    cmd, intent = AgentCore(w.agent_config(1)).step(p.state, p.observations)
    return {"percept": len(codec.encode(p)), "intent": len(codec.encode(intent)), "command": len(codec.encode(cmd))}


def transport_floor(n: int, ticks: int = 1200, warmup: int = 200) -> dict:
    """Lock-step ticks of n echo processes (module docstring): tick time and CPU per tick."""
    import threading

    size = message_sizes(n)
    port = free_port()
    bus = ZenohBus(mode="router", listen=[f"tcp/127.0.0.1:{port}"])
    procs = [subprocess.Popen([sys.executable, "-c", _ECHO, f"tcp/127.0.0.1:{port}", str(i), str(ROOT),
                               str(size["intent"]), str(size["command"])]) for i in range(n)]
    cv, got, alive = threading.Condition(), set(), set()

    def on_cmd(key: str, payload: bytes) -> None:
        with cv:
            got.add(key)
            cv.notify_all()

    def on_alive(key: str, up: bool) -> None:
        with cv:
            (alive.add if up else alive.discard)(key)
            cv.notify_all()

    try:
        bus.subscribe("echo/c/*", on_cmd, inline=True)
        bus.subscribe("echo/i/*", lambda k, p: None, inline=True)
        bus.subscribe_liveliness("echo/alive/*", on_alive)
        with cv:
            if not cv.wait_for(lambda: len(alive) == n, 120):
                raise RuntimeError(f"echo processes missing: {n - len(alive)} of {n}")
        time.sleep(1.0)  # let the subscriptions settle
        tick, cpu0 = [], None
        for k in range(warmup + ticks):
            if k == warmup:
                cpu0 = _cpu_s([os.getpid()] + [p.pid for p in procs])
            t0 = time.perf_counter()
            with cv:
                got.clear()
            for i in range(n):
                bus.publish(f"echo/p/{i}", b"%08d" % k + bytes(size["percept"] - 8))
            with cv:
                if not cv.wait_for(lambda: len(got) == n, 30):
                    raise RuntimeError(f"tick {k}: an echo did not answer")
            tick.append(time.perf_counter() - t0)
        cpu1 = _cpu_s([os.getpid()] + [p.pid for p in procs])
    finally:
        for p in procs:
            p.kill()
            p.wait()
        bus.close()
    tick_ms = 1e3 * np.asarray(tick[warmup:])
    row = {"agents": n, "logic": "echo (transport only)", "ticks": ticks, "message_bytes": size,
           "tick_median_ms": float(np.median(tick_ms)), "tick_p95_ms": float(np.percentile(tick_ms, 95)),
           "world_cpu_ms_per_tick": 1e3 * (cpu1[0] - cpu0[0]) / ticks,
           "agent_cpu_ms_per_tick": 1e3 * (sum(cpu1[1:]) - sum(cpu0[1:])) / ticks / n,
           "load_avg_1min": os.getloadavg()[0]}
    print(f"transport floor {n:2d} echo processes: tick {row['tick_median_ms']:6.2f} ms median "
          f"(world CPU {row['world_cpu_ms_per_tick']:.2f} ms/tick, each echo {row['agent_cpu_ms_per_tick']:.2f})",
          flush=True)
    return row


def _thread_cpu_s(pid: int) -> dict[str, float]:
    """User + system CPU seconds of a process so far, summed by thread name: "python" is the
    interpreter's threads, the others Zenoh's runtime (rx-*, tx-*, acc-*, app-*). Linux /proc."""
    hz, out = os.sysconf("SC_CLK_TCK"), {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            text = Path(f"/proc/{pid}/task/{tid}/stat").read_text()
        except FileNotFoundError:  # a thread that ended meanwhile
            continue
        name = text.split("(", 1)[1].rsplit(")", 1)[0]
        fields = text.rsplit(")", 1)[1].split()
        out[f"{tid}:{name}"] = (int(fields[11]) + int(fields[12])) / hz
    return out


def _diff(before: dict[str, float], after: dict[str, float]) -> dict[str, float]:
    """CPU seconds between two _thread_cpu_s samples, by thread name (python / zenoh)."""
    out = {"python": 0.0, "zenoh": 0.0}
    for k, v in after.items():
        name = k.split(":", 1)[1]
        out["python" if name.startswith("python") else "zenoh"] += v - before.get(k, 0.0)
    return out


def _cpu_s(pids: list[int]) -> list[float]:
    """User + system CPU seconds of each process so far (Linux /proc)."""
    hz = os.sysconf("SC_CLK_TCK")
    out = []
    for pid in pids:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        out.append((int(fields[11]) + int(fields[12])) / hz)
    return out


def realtime_run(n: int, duration: float) -> dict:
    sc = circle_encounter(n, duration=duration, name=f"bench-rt-circle{n}")
    dw, res, wall, load = run_distributed(sc, "realtime", speed_factor=1.0)
    missed = [e for e in res.events if e["kind"] == "command_missed"]
    after = [e for e in missed if e["t"] >= WARMUP_S]
    solves = np.array([s for v in res.solve_times.values() for s in v])
    row = {"agents": n, "simulated_s": duration, "run_wall_s": wall, "missed_total": len(missed),
           "missed_after_warmup": len(after), "missed_share_after_warmup": len(after) / (n * (duration - WARMUP_S)),
           "solve_median_ms": 1e3 * float(np.median(solves)), "solve_p95_ms": 1e3 * float(np.percentile(solves, 95)),
           "overruns": dw.overruns, "load_avg_1min": load, "keeps_real_time": not after and dw.overruns == 0}
    print(f"real time {n:2d} agents: missed {len(after)} after warm-up ({len(missed)} in all), solve "
          f"{row['solve_median_ms']:.0f} ms median / {row['solve_p95_ms']:.0f} ms p95 -> "
          f"{'keeps' if row['keeps_real_time'] else 'does not keep'} real time (load {load:.1f})", flush=True)
    return row


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "distributed.json"))
    ap.add_argument("--lockstep-s", type=float, default=60.0, help="simulated seconds of each lock-step run")
    ap.add_argument("--realtime-s", type=float, default=60.0, help="simulated (= wall) seconds of each real-time run")
    ap.add_argument("--ns", default="2,4,6,8,10,12,14,16,20,24",
                    help="aircraft counts of the real-time runs, tried in order until one misses a tick")
    ap.add_argument("--skip-realtime", action="store_true")
    a = ap.parse_args()
    out = {"machine": {"python": platform.python_version(), **machine(), "cores": os.cpu_count()},
           "scenario": "world.grid.circle_encounter(n, radius 15 km, 120 kt): n aircraft toward their antipodes",
           "lockstep": [], "transport_floor": [], "realtime": {"warmup_s": WARMUP_S, "runs": []}}
    for n in (2, 10):
        out["transport_floor"].append(transport_floor(n))
        for equipped in (False, True):
            out["lockstep"].append(lockstep_overhead(n, equipped, a.lockstep_s))
    if not a.skip_realtime:
        best = None
        for n in [int(x) for x in a.ns.split(",")]:
            row = realtime_run(n, a.realtime_s)
            out["realtime"]["runs"].append(row)
            if not row["keeps_real_time"]:
                break
            best = n
        out["realtime"]["largest_n_keeping_1hz"] = best
        print(f"largest number of aircraft keeping real time at 1 Hz: {best}")
    from results_store import record

    record(Path(a.out), out, "distributed runs over Zenoh: lock-step overhead per tick against the transport "
                             "floor, and the largest number of MPC aircraft keeping real time at 1 Hz")
    print(f"written: {a.out}")


if __name__ == "__main__":
    main()
