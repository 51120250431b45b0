"""Step responses of the MAVLink adapter on daa-sitl: lag, overshoot and steady ratio, per autopilot
loop and airframe, with the adapter's open and closed (adaptive) turn loop (issue 29).

    python benchmarks/step_response.py [--out docs/results/autopilot-tracking]

Everything runs on the simulated clock (``tests.test_sitl.Rig``: JSBSim behind the GUIDED endpoint,
the adapter over loopback MAVLink), so the figures are the same on every machine. The adapter is
commanded once a second, as an agent does: 10 s straight, +2 deg/s for 40 s, -2 for 40 s, then 40 s
each of +1, -1, +0.5, -0.5.

Measured as on the real ArduPlane (``../shared/docs/arduplane-guided.md``): the course rate over a
trailing 2 s window of 10 Hz telemetry; the times to 63 % and 90 % of the steady rate count from the
segment's first command (so they include up to 1 s until the next command and the window's lag);
the steady rate is the mean over the last 20 s of a segment; the overshoot is the peak over it.
Writes ``step_response.json`` and ``README.md`` into ``--out``.
"""
from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bus_schemas.units import KT  # noqa: E402
from tests.test_sitl import Rig  # noqa: E402
from world.sitl.arduplane import GuidedParams  # noqa: E402

SEGMENTS = [(0.0, 10), (2.0, 40), (-2.0, 40), (1.0, 40), (-1.0, 40), (0.5, 40), (-0.5, 40)]
WINDOW_S = 2.0  # trailing window of the course rate (the facts doc's)
STEADY_S = 20.0  # the last seconds of a segment that count as steady
CASES = {
    "ArduPlane loop, J3Cub 25 m/s": dict(speed_kt=25.0 / KT, model="J3Cub"),
    "ArduPlane loop, DHC6 120 kt": dict(speed_kt=120.0),
    "ArduPlane loop GUIDED_P=1000, J3Cub 25 m/s": dict(speed_kt=25.0 / KT, model="J3Cub",
                                                     guided=GuidedParams(GUIDED_P=1000.0)),
    "earlier rate loop, J3Cub 25 m/s": dict(speed_kt=25.0 / KT, model="J3Cub", loop="rate"),
    "earlier rate loop, DHC6 120 kt": dict(speed_kt=120.0, loop="rate"),
}


def fly(case: dict, turn_loop: str) -> list[dict]:
    rig = Rig(turn_loop=turn_loop, **case)
    try:
        ap = rig.ap
        assert ap.connect(10, rig.step) and ap.wait_fix(5, rig.step) and ap.set_guided(3, rig.step, hold=True)
        samples = []  # (t, course) at 10 Hz
        out, t_seg = [], []
        for u_deg, seconds in SEGMENTS:
            start = ap.fix.t
            seg = []
            for _ in range(seconds):
                assert ap.command_turn_rate(math.radians(u_deg))
                for _ in range(10):
                    rig.fly(0.1)
                    samples.append((ap.fix.t, ap.fix.sigma))
                    seg.append((ap.fix.t - start, _rate(samples)))
            t_seg.append(seg)
            if u_deg != 0.0:
                out.append(_measure(u_deg, seg, k=ap.k))
        return out
    finally:
        rig.close()


def _rate(samples) -> float:
    t1, c1 = samples[-1]
    old = [s for s in samples if s[0] <= t1 - WINDOW_S + 1e-6]
    if not old:
        return 0.0
    t0, c0 = old[-1]
    return math.degrees(math.remainder(c1 - c0, 2 * math.pi)) / (t1 - t0)


def _measure(u: float, seg, k: float) -> dict:
    t_end = seg[-1][0]
    steady_vals = [r for t, r in seg if t >= t_end - STEADY_S]
    steady = sum(steady_vals) / len(steady_vals)
    prev = seg[0][1] if seg else 0.0
    def first(share):
        goal = prev + share * (steady - prev)
        return next((t for t, r in seg if (r - goal) * (steady - prev) >= 0), None)
    peak = max((r * math.copysign(1, u) for _, r in seg))
    return {"command_deg_s": u, "steady_deg_s": round(steady, 4), "steady_ratio": round(steady / u, 4),
            "t63_s": first(0.63), "t90_s": first(0.90),
            "overshoot": round(peak / abs(steady) - 1.0, 4) if steady else None, "k_at_end": round(k, 3)}


# The facts doc's heading turns at 25 m/s: (param3 a, turn), and what the real ArduPlane SITL flew
FACT_TURNS = [(5.0, 120.0, {"largest_roll_deg": 31.4, "peak_rate_deg_s": 8.4, "coordinated_deg_s": 11.5, "t5_s": 18.0}),
              (10.0, 120.0, {"largest_roll_deg": 50.4, "peak_rate_deg_s": 15.75, "coordinated_deg_s": 22.9, "t5_s": 12.0}),
              (20.0, 150.0, {"largest_roll_deg": 68.4, "peak_rate_deg_s": 33.8, "coordinated_deg_s": 45.8, "t5_s": 11.3})]
FACT_ROLL_LIMIT_DEG = 65.0  # the measured SITL rolled to 68.4 deg at a = 20: its limit was not the default 45


def heading_turns() -> list[dict]:
    """One CHANGE_HEADING far from the present course, flown by the ArduPlane loop on the J3Cub at
    25 m/s, measured as the facts doc measured the real one (ATTITUDE.yaw at 5 Hz, 2 s means)."""
    from world.sitl.arduplane import G
    from world.sitl.vehicle import FixedWingSim

    out = []
    for a, turn, real in FACT_TURNS:
        v = FixedWingSim(47.0, 8.0, 300.0, 0.0, 25.0, model="J3Cub", guided=GuidedParams(ROLL_LIMIT_DEG=FACT_ROLL_LIMIT_DEG))
        v.step(3.0)
        target = v.course + math.radians(turn)
        v.set_course(target, a)
        yaws, rolls, t5 = [], [], None
        for i in range(1, 301):
            v.step(0.2)
            yaws.append(v.attitude[2])
            rolls.append(abs(math.degrees(v.attitude[0])))
            if t5 is None and abs(math.remainder(target - v.attitude[2], 2 * math.pi)) < math.radians(5.0):
                t5 = 0.2 * i
        rates = [math.degrees(math.remainder(b - a_, 2 * math.pi)) / 0.2 for a_, b in zip(yaws, yaws[1:])]
        peak = max(sum(rates[i:i + 10]) / 10 for i in range(len(rates) - 10))
        bank = min(math.atan(a / G), math.radians(FACT_ROLL_LIMIT_DEG))
        coord = math.degrees(G * math.tan(bank) / 25.0)
        out.append({"accel_limit_mps2": a, "turn_deg": turn, "bank_limit_deg": round(math.degrees(bank), 1),
                    "largest_roll_deg": round(max(rolls), 1), "peak_rate_deg_s": round(peak, 2),
                    "coordinated_deg_s": round(coord, 2), "peak_ratio": round(peak / coord, 3),
                    "t5_s": t5, "real": real, "real_peak_ratio": round(real["peak_rate_deg_s"] / real["coordinated_deg_s"], 3)})
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("docs/results/autopilot-tracking"))
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    results = {"code_version": commit, "segments": SEGMENTS, "window_s": WINDOW_S, "steady_s": STEADY_S, "cases": {}}
    for name, case in CASES.items():
        for loop in ("open", "adaptive"):
            rows = fly(case, loop)
            results["cases"][f"{name} | adapter {loop}"] = rows
            print(f"{name:45s} {loop:8s} " + " ".join(f"{r['command_deg_s']:+.1f}:{r['steady_ratio']:.3f}" for r in rows),
                  flush=True)
            (a.out / "step_response.json").write_text(json.dumps(results, indent=1) + "\n")  # partial results as we go
    lines = ["| autopilot loop, airframe | adapter | steady ratio +2 / -2 / +1 / -1 / +0.5 / -0.5 | 0 -> +2: t63, t90 (s), overshoot | +2 -> -2: t63, t90 (s), overshoot | k at end |",
             "|---|---|---|---|---|---|"]
    for key, rows in results["cases"].items():
        name, loop = key.split(" | adapter ")
        ratios = " / ".join(f"{r['steady_ratio']:.3f}" for r in rows)
        s1, s2 = rows[0], rows[1]
        fmt = lambda r: f"{r['t63_s']:.1f}, {r['t90_s']:.1f}, {100 * r['overshoot']:.0f} %"  # noqa: E731
        lines.append(f"| {name} | {loop} | {ratios} | {fmt(s1)} | {fmt(s2)} | {rows[-1]['k_at_end']:.2f} |")
    results["heading_turns"] = turns = heading_turns()
    (a.out / "step_response.json").write_text(json.dumps(results, indent=1) + "\n")
    lines += ["", "| param3 a (m/s²), turn | bank limit | largest roll (real) | peak yaw rate, 2 s mean (real) | "
              "coordinated at the limit | peak / coordinated (real) | time to within 5° (real) |", "|---|---|---|---|---|---|---|"]
    for r in turns:
        re_ = r["real"]
        lines.append(f"| {r['accel_limit_mps2']:g}, {r['turn_deg']:g}° | {r['bank_limit_deg']}° | {r['largest_roll_deg']}° "
                     f"({re_['largest_roll_deg']}°) | {r['peak_rate_deg_s']} °/s ({re_['peak_rate_deg_s']}) | "
                     f"{r['coordinated_deg_s']} °/s | {r['peak_ratio']:.2f} ({r['real_peak_ratio']:.2f}) | "
                     f"{r['t5_s']:.1f} s ({re_['t5_s']} s) |")
    table = "\n".join(lines)
    (a.out / "table.md").write_text(table + "\n")
    print(table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
