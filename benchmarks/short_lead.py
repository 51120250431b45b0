"""Encounters that are in conflict from the first tick: both aircraft equipped, closest approach
planned 150 s or 200 s after the start (the grid's is 300 s), so the conflict is detected before
either aircraft has received the other's plan. Every track, speed and deterministic delay of the
grid; LDWC, NMAC, HMD, AFD per run, written to a JSON file.

    python benchmarks/short_lead.py [--out benchmarks/results/short_lead.json]
"""
from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from daa.runner import run_inprocess  # noqa: E402
from world.grid import AC2_SPEEDS_KT, RELATIVE_TRACKS_DEG, paper_encounter  # noqa: E402
from world.provenance import code_fingerprint  # noqa: E402

LEADS_S = (150.0, 200.0)  # planned CPA after the start (ours: inside the 240 s detection look-ahead)
AFTER_CPA_S = 200.0  # simulated after the planned CPA
RHO_M = 1.8 * 1852.0  # sided variant's horizontal separation (paper §III, 1.8 NM)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/short_lead.json"))
    a = ap.parse_args()
    runs, t0, code = [], time.time(), code_fingerprint()  # the code that runs, before anything else can change
    for track, speed, delay, lead in itertools.product(RELATIVE_TRACKS_DEG, AC2_SPEEDS_KT,
                                                       ("auto", "quick", "slow"), LEADS_S):
        sc = paper_encounter(track, speed, "all", delay=delay, t_cpa=lead, duration=lead + AFTER_CPA_S)
        m = run_inprocess(sc).metrics
        runs.append({"track_deg": track, "speed_kt": speed, "delay": delay, "t_cpa_s": lead,
                     "ldwc": bool(m.ldwc), "nmac": bool(m.nmac), "hmd_m": round(m.hmd_m, 1),
                     "afd_m": round(m.afd_m, 1)})
        print(f"{track:5.0f} {speed:5.0f} {delay:6s} cpa {lead:4.0f} s  LDWC {'yes' if m.ldwc else 'no '} "
              f"NMAC {'yes' if m.nmac else 'no '} HMD {m.hmd_m:6.0f} m  AFD {m.afd_m:6.0f} m", flush=True)
    summary = {"runs": len(runs), "ldwc": sum(r["ldwc"] for r in runs), "nmac": sum(r["nmac"] for r in runs),
               "below_rho": sum(r["hmd_m"] < RHO_M for r in runs), "min_hmd_m": min(r["hmd_m"] for r in runs),
               "max_afd_m": max(r["afd_m"] for r in runs),
               "mean_afd_m": round(sum(r["afd_m"] for r in runs) / len(runs), 1)}
    doc = {"code": code, "date": time.strftime("%Y-%m-%d"), "wall_s": round(time.time() - t0, 1),
           "summary": summary, "runs": runs}
    from results_store import record

    record(a.out, doc, "the all-equipped encounters in conflict from the first tick (CPA 150 s and 200 s after the start)")
    print(json.dumps(summary), f"-> {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
