"""The side rows' entry funnel (logic parameters ``funnel_rho`` and ``funnel_rho_equipped``, both set
to the same length here: against every intruder) against the full-information bound: every
deterministic row of the grid (3 delays x partial / all x 8 encounters) at each funnel length,
LDWC, NMAC, HMD, AFD and AFD / bound per run, and per row the mean AFD and the mean ratio. The
bound is read from ``docs/results/bound/bounds.json`` (``daa bound``; it does not depend on the
delay). The runs in docs/results/funnel were made when one parameter (``funnel_rho``) set both.

Runs go one per line to ``OUT_DIR/runs.jsonl`` as they finish (a rerun skips those already there)
and the summary to ``OUT_DIR/summary.json`` and ``summary.md``.

    python benchmarks/funnel.py [--funnels 1,3,5] [--workers 2] [--out-dir docs/results/funnel]
"""
from __future__ import annotations

import argparse
import itertools
import json
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from world.grid import AC2_SPEEDS_KT, RELATIVE_TRACKS_DEG, paper_encounter  # noqa: E402
from world.provenance import code_fingerprint  # noqa: E402

from compare_runs import this_codes_runs  # noqa: E402  (benchmarks/, the script's folder)

DELAYS = ("auto", "quick", "slow")
EQUIPAGES = ("partial", "all")
RHO_M = 1.8 * 1852.0  # sided variant's horizontal separation (paper §III, 1.8 NM)


def _one(job: tuple) -> dict:
    from daa.runner import run_inprocess

    funnel, delay, eq, track, speed = job
    sc = paper_encounter(track, speed, eq, delay=delay,
                         logic_settings={"funnel_rho": funnel, "funnel_rho_equipped": funnel})
    m = run_inprocess(sc).metrics
    return {"funnel_rho": funnel, "delay": delay, "equipage": eq, "track_deg": track, "speed_kt": speed,
            "ldwc": bool(m.ldwc), "nmac": bool(m.nmac), "hmd_m": round(m.hmd_m, 1), "afd_m": round(m.afd_m, 1)}


def _warm() -> None:
    from agent.sqp import warm_up_kernels

    warm_up_kernels()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--funnels", default="1,3,5", help="funnel lengths in rho, comma-separated")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out-dir", type=Path, default=ROOT / "docs" / "results" / "funnel")
    ap.add_argument("--bounds", type=Path, default=ROOT / "docs" / "results" / "bound" / "bounds.json")
    a = ap.parse_args()
    funnels = [float(f) for f in a.funnels.split(",") if f.strip()]
    if not a.bounds.is_file():
        sys.exit(f"error: no bounds file {a.bounds} (run daa bound first)")
    bound = {b["scenario"]: b["afd_bound_m"] for b in json.loads(a.bounds.read_text())}
    a.out_dir.mkdir(parents=True, exist_ok=True)
    runs_path = a.out_dir / "runs.jsonl"
    code = code_fingerprint()
    done = {(r["funnel_rho"], r["delay"], r["equipage"], r["track_deg"], r["speed_kt"]): r
            for r in this_codes_runs(runs_path, code)}
    jobs = [j for j in itertools.product(funnels, DELAYS, EQUIPAGES, RELATIVE_TRACKS_DEG, AC2_SPEEDS_KT)
            if j not in done]
    t0 = time.time()
    with open(runs_path, "a") as out, ProcessPoolExecutor(a.workers, initializer=_warm) as pool:
        for r in pool.map(_one, jobs):
            r["code"] = code
            r["afd_over_bound"] = round(r["afd_m"] / bound[f"paper-{r['track_deg']:.0f}deg-{r['speed_kt']:.0f}kt-"
                                                         f"{r['equipage']}"], 3)
            out.write(json.dumps(r) + "\n")
            out.flush()
            done[(r["funnel_rho"], r["delay"], r["equipage"], r["track_deg"], r["speed_kt"])] = r
            print(f"funnel {r['funnel_rho']:3.1f} {r['delay']:5s} {r['equipage']:7s} {r['track_deg']:5.0f} "
                  f"{r['speed_kt']:4.0f}: HMD {r['hmd_m']:6.0f} m AFD {r['afd_m']:6.0f} m "
                  f"({r['afd_over_bound']:.2f} x bound){'  LDWC' if r['ldwc'] else ''}", flush=True)
    rows = []
    for f, delay, eq in itertools.product(funnels, DELAYS, EQUIPAGES):
        rs = [r for k, r in done.items() if k[:3] == (f, delay, eq)]
        rows.append({"funnel_rho": f, "delay": delay, "equipage": eq, "runs": len(rs),
                     "ldwc": sum(r["ldwc"] for r in rs), "nmac": sum(r["nmac"] for r in rs),
                     "min_hmd_m": min(r["hmd_m"] for r in rs),
                     "mean_afd_m": round(statistics.mean(r["afd_m"] for r in rs), 1),
                     "mean_afd_over_bound": round(statistics.mean(r["afd_over_bound"] for r in rs), 3)})
    doc = {"code": code, "date": time.strftime("%Y-%m-%d"), "wall_s": round(time.time() - t0, 1),
           "rho_m": RHO_M, "rows": rows}
    (a.out_dir / "summary.json").write_text(json.dumps(doc, indent=1) + "\n")
    md = ["| delay | equipped | " + " | ".join(f"funnel {f:g} ρ: AFD (x bound)" for f in funnels) + " |",
          "|---|---|" + "---|" * len(funnels)]
    for delay, eq in itertools.product(DELAYS, EQUIPAGES):
        cells = [next(r for r in rows if (r["funnel_rho"], r["delay"], r["equipage"]) == (f, delay, eq))
                 for f in funnels]
        md.append(f"| {delay} | {eq} | " + " | ".join(
            f"{c['mean_afd_m']:.0f} ({c['mean_afd_over_bound']:.2f})" + (f", LDWC {c['ldwc']}" if c["ldwc"] else "")
            for c in cells) + " |")
    (a.out_dir / "summary.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))
    print(f"LDWC {sum(r['ldwc'] for r in rows)}, NMAC {sum(r['nmac'] for r in rows)}, "
          f"smallest HMD {min(r['min_hmd_m'] for r in rows):.1f} m -> {a.out_dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
