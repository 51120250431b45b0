"""The MPC with and without its separation margin for sensor errors, run by run, per row.

Reads the runs of a table flown with a margin (a ``--logic-config`` column, by default
``docs/results/near-optimal/margin/logic.toml``'s ``mpc-margin``) and those of a table of the default
``mpc`` (margin 0), matches them by row, encounter and seed, and writes per row: the runs matched,
how many pass inside rho with and without, the smallest HMD and the mean AFD of each.

Usage: python benchmarks/margin_compare.py MARGIN/runs.jsonl DEFAULT/runs.jsonl [--margin-logic mpc-margin]
       [--out docs/results/near-optimal/margin-2026-12-24/compare.json]
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
from collections import defaultdict
from pathlib import Path

RHO_M = 1.8 * 1852.0  # the paper's separation radius (§IV)


def _runs(path: Path, logic: str) -> dict[tuple, dict]:
    out = {}
    for line in path.read_text().splitlines():
        r = json.loads(line)
        s = r["spec"]
        if s["logic"] != logic:
            continue
        row = f"{s['delay']}-{'sens' if s['sensor_errors'] else 'nosens'}-{s['equipage']}"
        out[(row, s["rel_track"], s["speed_kt"], s["seed"])] = r
    return out


def compare(with_margin: dict, without: dict) -> list[dict]:
    by_row = defaultdict(list)
    for k, r in with_margin.items():
        if k in without:
            by_row[k[0]].append((r, without[k]))
    rows = []
    for row, pairs in sorted(by_row.items()):
        w, wo = [p[0] for p in pairs], [p[1] for p in pairs]
        rows.append({"row": row, "runs": len(pairs),
                     "below_rho_without": sum(r["hmd_m"] < RHO_M for r in wo),
                     "below_rho_with": sum(r["hmd_m"] < RHO_M for r in w),
                     "ldwc_without": sum(bool(r["ldwc"]) for r in wo), "ldwc_with": sum(bool(r["ldwc"]) for r in w),
                     "min_hmd_without": round(min(r["hmd_m"] for r in wo), 1),
                     "min_hmd_with": round(min(r["hmd_m"] for r in w), 1),
                     "mean_afd_without": round(statistics.mean(r["afd_m"] for r in wo), 1),
                     "mean_afd_with": round(statistics.mean(r["afd_m"] for r in w), 1)})
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("margin", type=Path)
    ap.add_argument("default", type=Path)
    ap.add_argument("--margin-logic", default="mpc-margin")
    ap.add_argument("--out", type=Path, default=Path("docs/results/near-optimal/margin-2026-12-24/compare.json"))
    a = ap.parse_args()
    rows = compare(_runs(a.margin, a.margin_logic), _runs(a.default, "mpc"))
    if not rows:
        print("no run of the two tables matches", file=sys.stderr)
        return 1
    for r in rows:
        print(f"{r['row']:22s} {r['runs']:3d} runs: below rho {r['below_rho_without']} -> {r['below_rho_with']}, "
              f"smallest HMD {r['min_hmd_without']:.0f} -> {r['min_hmd_with']:.0f} m, "
              f"mean AFD {r['mean_afd_without']:.0f} -> {r['mean_afd_with']:.0f} m")
    out = {"margin_file": str(a.margin), "default_file": str(a.default), "margin_logic": a.margin_logic,
           "rho_m": RHO_M, "rows": rows}
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
