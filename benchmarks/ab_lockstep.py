"""Benchmark: lock-step overhead of this checkout against an older revision, interleaved in one run.

The machines are noisy (the same 10-agent figure moves by 30 % between runs minutes apart), so a
change to the transport is judged by a ratio measured here: the baseline revision is checked out
in a git worktree, and both run `bench_distributed.lockstep_overhead` (route-following agents on
the circle encounter, 2 and 10 agents) alternately, --reps times each. Reports the median over the
repetitions of each per-run median overhead, and the ratio new / baseline.

Usage: python benchmarks/ab_lockstep.py --baseline REV [--reps 3] [--seconds 60] [--out FILE]
Writes benchmarks/results/ab_lockstep.json by default.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_ONE = """
import json, os, sys
root = sys.argv[1]
sys.path[:0] = [root + "/benchmarks", root]
os.chdir(root)
import bench_distributed as b
r = {n: b.lockstep_overhead(n, False, float(sys.argv[2]))["overhead_median_ms"] for n in (2, 10)}
print("RESULT " + json.dumps(r))
"""


def one_run(root: Path, seconds: float) -> dict[str, float]:
    """Both agent counts on the code at ``root`` (its agents are started from there too)."""
    p = subprocess.run([sys.executable, "-c", _ONE, str(root), str(seconds)], capture_output=True, text=True,
                       timeout=1800)
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("RESULT ")]
    if p.returncode != 0 or not lines:
        raise RuntimeError(f"benchmark at {root} failed (exit {p.returncode}): {p.stderr[-2000:]}")
    return json.loads(lines[-1][len("RESULT "):])


def git(*args: str) -> str:
    return subprocess.run(["git", *args], cwd=ROOT, check=True, capture_output=True, text=True).stdout.strip()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", required=True, help="git revision to compare against")
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=60.0, help="simulated seconds of each run")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "ab_lockstep.json"))
    a = ap.parse_args()
    base_rev = git("rev-parse", a.baseline)
    new_rev = git("rev-parse", "HEAD") + ("+dirty" if git("status", "--porcelain", "--untracked-files=no") else "")
    runs: dict[str, list[dict]] = {"baseline": [], "new": []}
    with tempfile.TemporaryDirectory(prefix="daa-ab-", dir=ROOT.parent) as tmp:
        wt = Path(tmp) / "baseline"
        git("worktree", "add", "--detach", str(wt), base_rev)
        try:
            for rep in range(a.reps):
                for name, root in (("baseline", wt), ("new", ROOT)):
                    r = one_run(root, a.seconds)
                    r["load_avg_1min"] = os.getloadavg()[0]
                    runs[name].append(r)
                    print(f"rep {rep + 1} {name:8s}: 2 agents {r['2']:6.2f} ms, 10 agents {r['10']:6.2f} ms", flush=True)
        finally:
            git("worktree", "remove", "--force", str(wt))
    med = {name: {n: statistics.median(r[n] for r in rs) for n in ("2", "10")} for name, rs in runs.items()}
    out = {"date": time.strftime("%Y-%m-%d"), "machine": {"python": platform.python_version(), "cores": os.cpu_count()},
           "what": "lock-step overhead per tick (tick time minus slowest solve; route following: no solve), "
                   "median over ticks of one run; median over repetitions below",
           "baseline": base_rev, "new": new_rev, "reps": a.reps, "seconds": a.seconds, "runs": runs,
           "median_overhead_ms": med,
           "ratio_new_over_baseline": {n: med["new"][n] / med["baseline"][n] for n in ("2", "10")}}
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(out, indent=1))
    for n in ("2", "10"):
        print(f"{n:>2} agents: baseline {med['baseline'][n]:.2f} ms, new {med['new'][n]:.2f} ms, "
              f"ratio {out['ratio_new_over_baseline'][n]:.2f}")
    print(f"written: {a.out}")


if __name__ == "__main__":
    main()
