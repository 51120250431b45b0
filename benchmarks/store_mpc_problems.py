"""Record MPC problems from IPOPT runs of the paper grid, for tests/test_sqp.py.

Runs encounters with the IPOPT build, captures every solve's inputs (state, reference, intruder
predictions, side rows, fixed controls, the shifted previous plan) with IPOPT's plan and cost, and
keeps a spread of them: with and without side rows, rows with positive side slack, each delay.
Writes tests/data/mpc_problems.npz (or --out). Usage:
python benchmarks/store_mpc_problems.py [--per-run 8] [--out FILE]
"""
from __future__ import annotations

import argparse
import json
from dataclasses import asdict
from pathlib import Path

import numpy as np

from agent import mpc
from daa.runner import run_inprocess
from world.grid import paper_encounter

RUNS = [(90, 120, "partial", "auto"), (45, 120, "all", "slow"), (135, 140, "all", "quick"),
        (45, 140, "partial", "slow")]


def capture(case) -> list[dict]:
    probs = []
    orig = mpc.MpcSolver.solve

    def rec(self, x0, ref, intruders, normals=None, offsets=None, fixed_u=None, init_u=None):
        warm_u = None
        if self._warm is not None:
            w, n = self._warm["w"], self.p.horizon
            warm_u = np.append(w[self._nx + 1: self._nx + n], w[self._nx + n - 1]) * mpc.DEG
        sol = orig(self, x0, ref, intruders, normals, offsets, fixed_u, init_u)
        probs.append(dict(params=asdict(self.p), speed=self.speed, x0=np.asarray(x0, float), ref=np.asarray(ref, float),
                          intruders=np.asarray(intruders, float),
                          normals=np.zeros((0, 2)) if normals is None else np.asarray(normals, float),
                          offsets=np.zeros((0, self.p.horizon + 1)) if offsets is None else np.asarray(offsets, float),
                          fixed_u=np.zeros(0) if fixed_u is None else np.asarray(fixed_u, float),
                          warm_u=np.asarray(init_u if warm_u is None else warm_u, float),
                          ipopt_u=sol.u, ipopt_cost=sol.cost, ipopt_status=sol.status,
                          side_slack_m=float(sol.side_slack_m.max()), case="/".join(map(str, case))))
        return sol

    mpc.MpcSolver.solve = rec
    try:
        h, v, eq, d = case
        run_inprocess(paper_encounter(h, v, eq, delay=d, logic_settings={"solver": "ipopt"}))
    finally:
        mpc.MpcSolver.solve = orig
    return probs


def pick(probs: list[dict], n: int) -> list[dict]:
    """n problems: half with active side rows (some with positive side slack), the rest spread."""
    rows = [p for p in probs if np.isfinite(p["offsets"]).any()]
    slack = [p for p in rows if p["side_slack_m"] > 1.0]
    plain = [p for p in probs if not np.isfinite(p["offsets"]).any()]
    out = []
    for group, k in ((slack, n // 4), (rows, n // 2 - n // 4), (plain, n - n // 2)):
        if group:
            idx = np.linspace(0, len(group) - 1, min(k, len(group))).round().astype(int)
            out += [group[i] for i in idx]
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--per-run", type=int, default=8)
    ap.add_argument("--out", type=Path, default=Path(__file__).parents[1] / "tests" / "data" / "mpc_problems.npz")
    args = ap.parse_args()
    chosen = []
    for case in RUNS:
        got = pick(capture(case), args.per_run)
        print(f"{case}: {len(got)} problems", flush=True)
        chosen += got
    arrays = {}
    meta = []
    for i, p in enumerate(chosen):
        for k in ("x0", "ref", "intruders", "normals", "offsets", "fixed_u", "warm_u", "ipopt_u"):
            arrays[f"{i}/{k}"] = p[k]
        meta.append({k: p[k] for k in ("params", "speed", "ipopt_cost", "ipopt_status", "side_slack_m", "case")})
    arrays["meta"] = np.array(json.dumps(meta))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(args.out, **arrays)
    print(f"written: {args.out} ({len(chosen)} problems)")


if __name__ == "__main__":
    main()
