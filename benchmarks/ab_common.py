"""What the interleaved A/B benchmarks share (ab_lockstep.py, ab_inprocess.py): the baseline
revision in a git worktree beside the repository, both trees run alternately, and a child
process's result read from its last ``RESULT <json>`` line."""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def git(*args: str) -> str:
    return subprocess.run(["git", *args], cwd=ROOT, check=True, capture_output=True, text=True).stdout.strip()


def revisions(baseline: str) -> tuple[str, str]:
    """The baseline's full hash, and this checkout's (``+dirty`` with uncommitted changes)."""
    new = git("rev-parse", "HEAD") + ("+dirty" if git("status", "--porcelain", "--untracked-files=no") else "")
    return git("rev-parse", baseline), new


def child_result(code: str, root: Path, *args: str, env: dict | None = None, timeout: float = 1800):
    """Run ``python -c code root *args`` in ``root``; the JSON of its last ``RESULT`` line."""
    p = subprocess.run([sys.executable, "-c", code, str(root), *args], cwd=root, capture_output=True, text=True,
                       timeout=timeout, env=env)
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("RESULT ")]
    if p.returncode != 0 or not lines:
        raise RuntimeError(f"benchmark at {root} failed (exit {p.returncode}): {p.stderr[-2000:]}")
    return json.loads(lines[-1][len("RESULT "):])


def interleaved(base_rev: str, reps: int, one: Callable[[Path], dict | list],
                show: Callable[[int, str, dict | list], None]) -> dict[str, list]:
    """``one(root)`` on the baseline's worktree and on this checkout, alternately, ``reps`` times
    each; ``show(rep, name, result)`` after each. Returns the results by "baseline" / "new"."""
    runs: dict[str, list] = {"baseline": [], "new": []}
    with tempfile.TemporaryDirectory(prefix="daa-ab-", dir=ROOT.parent) as tmp:
        wt = Path(tmp) / "baseline"
        git("worktree", "add", "--detach", str(wt), base_rev)
        try:
            for rep in range(reps):
                for name, root in (("baseline", wt), ("new", ROOT)):
                    r = one(root)
                    runs[name].append(r)
                    show(rep, name, r)
        finally:
            git("worktree", "remove", "--force", str(wt))
    return runs


def ab_parser(doc: str, default_out: str, reps: int) -> argparse.ArgumentParser:
    """The options every interleaved A/B benchmark takes: --baseline, --reps and --out (a file in
    benchmarks/results by default)."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--baseline", required=True, help="git revision to compare against")
    ap.add_argument("--reps", type=int, default=reps)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / default_out))
    return ap


def write_json(path: str | Path, doc: dict) -> None:
    """Append this measurement to the benchmark's result file (``results_store``) and say where."""
    from results_store import record

    record(Path(path), doc, doc.get("what", "an interleaved A/B of two code versions"))
    print(f"written: {path}")
