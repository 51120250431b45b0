"""Compare two tables' runs, run by run: the same settings flown by other code or on another machine.

Runs are matched by their key without the code and network fingerprints (``|code=``, ``|nets=``),
so a table re-flown after a change that should not move any trajectory, or on another CPU, can be
checked against the one before it. Prints and writes (``--out``, JSON) per logic: runs matched,
runs with every metric equal to the last bit, the largest AFD and HMD differences, the largest
change of a row's mean AFD, and whether LDWC / NMAC changed in any run; with each side's machine
(``world.provenance.machine``) where its runs recorded one.

Usage: python benchmarks/compare_runs.py A/runs.jsonl B/runs.jsonl [--out F.json]
"""
from __future__ import annotations

import argparse
import json
import re
import statistics
from collections import defaultdict
from pathlib import Path

METRICS = ("ldwc", "nmac", "hmd_m", "afd_m")
_FINGERPRINTS = re.compile(r"\|(code|nets)=[^|]*")


def run_key(key: str) -> str:
    """A run's key without the code and network fingerprints: the same run on other code."""
    return _FINGERPRINTS.sub("", key)


def this_codes_runs(path: Path, code: str) -> list[dict]:
    """The records of ``path`` (a resumable runs file, one JSON object a line) made by ``code``."""
    if not Path(path).is_file():
        return []
    recs = [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]
    return [r for r in recs if r.get("code") == code]


def load(path: Path) -> dict[str, dict]:
    out = {}
    for line in Path(path).read_text().splitlines():
        if line.strip():
            rec = json.loads(line)
            out[run_key(rec["key"])] = rec
    return out


def row_of(key: str) -> str:
    logic, delay, sens, eq = key.split("|")[:4]
    return f"{logic} {delay}-{sens}-{eq}"


def compare(a: dict[str, dict], b: dict[str, dict]) -> dict:
    by_logic: dict[str, dict] = {}
    rows_a, rows_b = defaultdict(list), defaultdict(list)
    for k in sorted(set(a) & set(b)):
        logic = k.split("|")[0]
        s = by_logic.setdefault(logic, {"matched": 0, "identical": 0, "afd_max_diff_m": 0.0, "hmd_max_diff_m": 0.0,
                                        "ldwc_or_nmac_changed": 0})
        ra, rb = a[k], b[k]
        s["matched"] += 1
        s["identical"] += all(ra[m] == rb[m] for m in METRICS)
        s["afd_max_diff_m"] = max(s["afd_max_diff_m"], abs(ra["afd_m"] - rb["afd_m"]))
        s["hmd_max_diff_m"] = max(s["hmd_max_diff_m"], abs(ra["hmd_m"] - rb["hmd_m"]))
        s["ldwc_or_nmac_changed"] += (ra["ldwc"] != rb["ldwc"]) or (ra["nmac"] != rb["nmac"])
        rows_a[row_of(k)].append(ra["afd_m"])
        rows_b[row_of(k)].append(rb["afd_m"])
    rows = {r: {"afd_mean_a_m": statistics.fmean(rows_a[r]), "afd_mean_b_m": statistics.fmean(rows_b[r])}
            for r in sorted(rows_a)}
    for r in rows.values():
        r["diff_m"] = r["afd_mean_b_m"] - r["afd_mean_a_m"]
    for logic, s in by_logic.items():
        mine = [v["diff_m"] for r, v in rows.items() if r.startswith(logic + " ")]
        s["row_afd_mean_max_diff_m"] = max((abs(d) for d in mine), default=0.0)
    return {"only_in_a": len(set(a) - set(b)), "only_in_b": len(set(b) - set(a)), "by_logic": by_logic, "rows": rows}


def machines(recs: dict[str, dict]) -> list:
    seen = []
    for r in recs.values():
        m = r.get("machine")
        if m is not None and m not in seen:
            seen.append(m)
    return seen


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a", type=Path)
    ap.add_argument("b", type=Path)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    a, b = load(args.a), load(args.b)
    res = {"a": str(args.a), "b": str(args.b), **compare(a, b),
           "machines_a": machines(a) or "not recorded", "machines_b": machines(b) or "not recorded"}
    for logic, s in res["by_logic"].items():
        print(f"{logic:8s} {s['matched']} runs matched, {s['identical']} identical to the last bit; largest difference "
              f"AFD {s['afd_max_diff_m']:.3g} m, HMD {s['hmd_max_diff_m']:.3g} m; row mean AFD moved by at most "
              f"{s['row_afd_mean_max_diff_m']:.3g} m; LDWC/NMAC changed in {s['ldwc_or_nmac_changed']} runs")
    if res["only_in_a"] or res["only_in_b"]:
        print(f"unmatched: {res['only_in_a']} runs only in A, {res['only_in_b']} only in B")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(res, indent=1))
        print(f"written: {args.out}")


if __name__ == "__main__":
    main()
