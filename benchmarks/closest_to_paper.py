"""Which of a table's logics comes closest to one of the paper's columns, row by row.

For each row of the paper's Table 1 (``../shared/docs/paper-table1.csv``) and each candidate logic of
a ``daa table`` folder: the difference of LDWC (percentage points), of NMAC (points) and of mean AFD
(as a share of the paper's), and which candidate is nearer on each; a row's verdict is the candidate
nearer on more of the three (LDWC first on a tie). Prints Markdown and writes it with the figures
as JSON beside the table (``closest_to_<paper logic>.md`` / ``.json``).

Usage: python benchmarks/closest_to_paper.py TABLE-DIR --logics acasxu,acasxu-coordinated
       [--paper-logic acasxu_caveat] [--paper ../shared/docs/paper-table1.csv]
"""
from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from daa.table import row_id  # noqa: E402  ("auto-nosens-partial", as the table's incomplete_rows name rows)
PAPER = ROOT.parent / "shared" / "docs" / "paper-table1.csv"


def paper_rows(path: Path, logic: str) -> dict[tuple, dict]:
    out = {}
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            if r["logic"] == logic:
                out[(r["delay"], r["sensor_errors"] == "yes", r["equipage"])] = {
                    k: float(r[k]) for k in ("ldwc_pct", "nmac_pct", "hmd_mean_m", "afd_mean_m")}
    if not out:
        raise SystemExit(f"{path}: no rows of logic {logic!r}")
    return out


def compare(table: dict, paper: dict[tuple, dict], logics: list[str]) -> list[dict]:
    ours = {(r["delay"], bool(r["sensor_errors"]), r["equipage"], r["logic"]): r for r in table["rows"]}
    incomplete = set(table.get("settings", {}).get("incomplete_rows") or {})  # "ROW-ID LOGIC"
    out = []
    for key, p in paper.items():
        row = {"delay": key[0], "sensor_errors": key[1], "equipage": key[2], "paper": p, "logics": {}}
        for lg in logics:
            o = ours.get((*key, lg))
            rid = f"{row_id(key)} {lg}"
            if o is None or rid in incomplete:
                row["logics"][lg] = None  # missing or incomplete: no verdict on it
                continue
            row["logics"][lg] = {"ldwc_pct": o["ldwc_pct"], "nmac_pct": o["nmac_pct"], "afd_mean_m": o["afd_mean"],
                                 "d_ldwc": abs(o["ldwc_pct"] - p["ldwc_pct"]),
                                 "d_nmac": abs(o["nmac_pct"] - p["nmac_pct"]),
                                 "d_afd": abs(o["afd_mean"] - p["afd_mean_m"]) / p["afd_mean_m"]}
        done = {lg: v for lg, v in row["logics"].items() if v is not None}
        if len(done) == len(logics) and len(logics) >= 2:
            wins = {lg: 0 for lg in logics}
            for m in ("d_ldwc", "d_nmac", "d_afd"):
                best = min(done[lg][m] for lg in logics)
                nearest = [lg for lg in logics if done[lg][m] == best]
                if len(nearest) == 1:
                    wins[nearest[0]] += 1
            top = max(wins.values())
            tied = [lg for lg in logics if wins[lg] == top]
            if len(tied) > 1:  # a tie on wins: the nearer LDWC, then the nearer AFD
                tied.sort(key=lambda lg: (done[lg]["d_ldwc"], done[lg]["d_afd"]))
            row["closest"] = tied[0]
        out.append(row)
    return out


def markdown(rows: list[dict], logics: list[str], paper_logic: str) -> str:
    head = ["row", f"paper ({paper_logic}) LDWC % / AFD m"] + [f"{lg} LDWC % / AFD m" for lg in logics] + ["closest"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        name = f"{r['delay']}/{'sens' if r['sensor_errors'] else 'nosens'}/{r['equipage']}"
        cells = [name, f"{r['paper']['ldwc_pct']:.1f} / {r['paper']['afd_mean_m']:.0f}"]
        for lg in logics:
            v = r["logics"][lg]
            cells.append("-" if v is None else f"{v['ldwc_pct']:.1f} / {v['afd_mean_m']:.0f}")
        cells.append(r.get("closest", "-"))
        lines.append("| " + " | ".join(cells) + " |")
    counts = {lg: sum(1 for r in rows if r.get("closest") == lg) for lg in logics}
    lines.append("")
    lines.append("Rows closest: " + ", ".join(f"{lg} {n}" for lg, n in counts.items())
                 + f" (of {sum(1 for r in rows if 'closest' in r)} rows with a verdict).")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("table", type=Path, help="a `daa table --out` folder (its table.json)")
    ap.add_argument("--logics", required=True, help="comma-separated logic columns of the table")
    ap.add_argument("--paper-logic", default="acasxu_caveat", help="the paper's column (paper-table1.csv 'logic')")
    ap.add_argument("--paper", type=Path, default=PAPER)
    a = ap.parse_args(argv)
    try:
        table = json.loads((a.table / "table.json").read_text())
    except (OSError, json.JSONDecodeError) as err:
        print(f"{a.table / 'table.json'}: {err}", file=sys.stderr)
        return 2
    logics = [s for s in a.logics.split(",") if s]
    rows = compare(table, paper_rows(a.paper, a.paper_logic), logics)
    md = markdown(rows, logics, a.paper_logic)
    print(md)
    stem = a.table / f"closest_to_{a.paper_logic}"
    stem.with_suffix(".md").write_text(md)
    stem.with_suffix(".json").write_text(json.dumps({"paper": str(a.paper), "paper_logic": a.paper_logic,
                                                     "logics": logics, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
