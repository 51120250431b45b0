"""The fast path (agent/sqp.py) against the IPOPT build (agent/mpc.py), and its failure handling.

tests/data/mpc_problems.npz holds 32 problems recorded from IPOPT runs of the paper grid
(benchmarks/store_mpc_problems.py): with and without side rows, with positive side slack, delays of
1, 4 and 12 s. Each problem carries the shifted previous plan both solvers start from.
"""
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from agent import sqp as sqp_mod
from agent.mpc_logic import logic_config
from bus_schemas.logic_settings import MpcSettings
from agent.mpc import MpcParams, MpcSolver
from agent.mpc_logic import MpcLogic, MpcLogicConfig
from agent.sqp import SqpSettings, SqpSolver
from agent.types import OwnState, Pose, Track
from bus_schemas import messages as msg
from daa.runner import run_inprocess
from world.grid import paper_encounter

DATA = Path(__file__).parent / "data" / "mpc_problems.npz"
DEG = math.pi / 180.0
REL_COST_TOL = 1e-4  # converged SQP cost may exceed IPOPT's by this share (the solvers' tolerances)
PLAN_TOL_DEG = 0.05  # or its plan agrees with IPOPT's within this, deg/s, at every step


def _problems():
    z = np.load(DATA)
    meta = json.loads(str(z["meta"]))
    out = []
    for i, m in enumerate(meta):
        p = {k: z[f"{i}/{k}"] for k in ("x0", "ref", "intruders", "normals", "offsets", "fixed_u", "warm_u", "ipopt_u")}
        p.update(m)
        p["params"] = MpcParams(**m["params"])
        out.append(p)
    return out


PROBLEMS = _problems()


def _args(p):
    normals = p["normals"] if len(p["normals"]) else None
    offsets = p["offsets"] if len(p["offsets"]) else None
    fixed = p["fixed_u"] if len(p["fixed_u"]) else None
    return p["x0"], p["ref"], p["intruders"], normals, offsets, fixed


def _sqp(p, **settings) -> SqpSolver:
    s = SqpSolver(p["params"], p["speed"], SqpSettings(**settings))
    s.restore_warm(np.append(p["warm_u"][0], p["warm_u"][:-1]))  # the solver shifts it back to warm_u
    return s


def test_the_stored_problems_cover_side_rows_slack_and_delays():
    with_rows = [p for p in PROBLEMS if np.isfinite(p["offsets"]).any()]
    assert len(PROBLEMS) >= 24 and len(with_rows) >= 12
    assert sum(p["side_slack_m"] > 1.0 for p in PROBLEMS) >= 4
    assert {len(p["fixed_u"]) for p in PROBLEMS} >= {1, 4, 12}


@pytest.mark.parametrize("i", range(len(PROBLEMS)))
def test_converged_sqp_is_no_worse_than_ipopt_from_the_same_start(i):
    p = PROBLEMS[i]
    x0, ref, q, n, h, fixed = _args(p)
    fast = _sqp(p, max_iter=40, step_tol_deg=1e-3, block_len=1)  # the full problem
    sol = fast.solve(x0, ref, q, n, h, fixed)
    assert sol.success, sol.status
    ipopt = MpcSolver(replace(p["params"], max_intruders=len(q)), p["speed"])
    ref_sol = ipopt.solve(x0, ref, q, n, h, fixed_u=fixed, init_u=p["warm_u"])
    # both plans scored by the same exact objective (IPOPT's own cost counts its relaxed bounds)
    c_fast = fast.objective(x0, sol.u, ref, q, n, h)
    c_ipopt = fast.objective(x0, ref_sol.u, ref, q, n, h)
    agree = float(np.max(np.abs(sol.u - ref_sol.u))) / DEG <= PLAN_TOL_DEG
    assert c_fast <= c_ipopt * (1.0 + REL_COST_TOL) or agree, (c_fast, c_ipopt, p["case"])
    assert np.all(np.abs(sol.u) <= p["params"].max_turn_rate + 1e-12)
    if fixed is not None:
        np.testing.assert_allclose(sol.u[:len(fixed)], fixed, atol=1e-12)


RATE_DEG = 0.5  # deg/s per s: tighter than the default, so that the rate rows bind in many problems


def _free_steps(u, fixed, steps=MpcParams().turn_accel_steps):
    """Changes of u between steps that the rate limit covers: the first ``steps`` free controls,
    the first of them against the last fixed one."""
    nfix = len(fixed) if fixed is not None else 0
    start = max(nfix, 1)
    return np.abs(np.diff(u)[start - 1:nfix + steps - 1])


@pytest.mark.parametrize("i", range(len(PROBLEMS)))
def test_with_a_turn_rate_change_limit_both_solvers_keep_it_and_agree(i):
    p = PROBLEMS[i]
    x0, ref, q, n, h, fixed = _args(p)
    prm = replace(p["params"], max_turn_accel=RATE_DEG * DEG)
    fast = SqpSolver(prm, p["speed"], SqpSettings(max_iter=40, step_tol_deg=1e-3, block_len=1))
    fast.restore_warm(np.append(p["warm_u"][0], p["warm_u"][:-1]))
    sol = fast.solve(x0, ref, q, n, h, fixed)
    assert sol.success, sol.status
    ipopt = MpcSolver(replace(prm, max_intruders=len(q)), p["speed"])
    ref_sol = ipopt.solve(x0, ref, q, n, h, fixed_u=fixed, init_u=p["warm_u"])
    for u in (sol.u, ref_sol.u):
        assert _free_steps(u, fixed).max() <= RATE_DEG * DEG * (1.0 + 1e-6) + 1e-9
    if fixed is not None:
        np.testing.assert_allclose(sol.u[:len(fixed)], fixed, atol=1e-12)
    c_fast = fast.objective(x0, sol.u, ref, q, n, h)
    c_ipopt = fast.objective(x0, ref_sol.u, ref, q, n, h)
    agree = float(np.max(np.abs(sol.u - ref_sol.u))) / DEG <= PLAN_TOL_DEG
    assert c_fast <= c_ipopt * (1.0 + REL_COST_TOL) or agree, (c_fast, c_ipopt, p["case"])


def test_the_turn_rate_change_limit_binds_in_the_stored_problems():
    """Without the limit, IPOPT's plans change u faster than RATE_DEG in many stored problems:
    the test above is not vacuous."""
    fast_changes = [_free_steps(p["ipopt_u"], p["fixed_u"] if len(p["fixed_u"]) else None).max() for p in PROBLEMS]
    assert sum(c > 1.2 * RATE_DEG * DEG for c in fast_changes) >= 8


@pytest.mark.parametrize("i", range(len(PROBLEMS)))
def test_one_real_time_iteration_never_makes_the_warm_start_worse(i):
    p = PROBLEMS[i]
    x0, ref, q, n, h, fixed = _args(p)
    s = _sqp(p, max_iter=1)  # one SQP iteration from the shifted plan
    sol = s.solve(x0, ref, q, n, h, fixed)
    warm = p["warm_u"].copy()
    if fixed is not None:
        warm[:len(fixed)] = fixed
    warm = np.clip(warm, -p["params"].max_turn_rate, p["params"].max_turn_rate)
    assert sol.success
    assert s.objective(x0, sol.u, ref, q, n, h) <= s.objective(x0, warm, ref, q, n, h) * (1 + 1e-12)


def test_states_are_the_rollout_of_the_plan():
    p = next(p for p in PROBLEMS if np.isfinite(p["offsets"]).any())
    x0, ref, q, n, h, fixed = _args(p)
    sol = _sqp(p).solve(x0, ref, q, n, h, fixed)
    from agent.mpc import rollout
    np.testing.assert_allclose(sol.states, rollout(x0, sol.u, p["speed"]), atol=1e-6)


def test_no_side_rows_without_a_conflict():
    p = PROBLEMS[0]
    x0, ref, q, n, h, fixed = _args(p)
    s = _sqp(p)
    off = np.full((len(q), len(ref)), np.nan)  # intruders known, but no side chosen: no rows
    sol = s.solve(x0, ref, q, np.zeros((len(q), 2)), off, fixed)
    assert sol.success and s.last_rows == 0 and np.all(sol.side_slack_m == 0.0)


def test_a_failing_qp_is_reported_not_raised(monkeypatch):
    p = PROBLEMS[0]
    x0, ref, q, n, h, fixed = _args(p)
    s = _sqp(p)
    monkeypatch.setattr(sqp_mod.daqp, "solve", lambda *a, **k: (np.zeros(a[0].shape[0]), 0.0, -1, {"lam": None}))
    sol = s.solve(x0, ref, q, n, h, fixed)
    assert not sol.success and "daqp" in sol.status
    assert np.all(np.isfinite(sol.u))


def _logic(solver="sqp", horizon=120):
    settings = MpcSettings(variant="sided", solver=solver, horizon=horizon)
    return MpcLogic(2, 61.73, [Pose(18520.0, 0.0, 0.0)], logic_config(settings, 2.0 * DEG, "predict", 1.0),
                    Pose(-18520.0, 0.0, 0.0))


def _head_on(t: float) -> tuple[OwnState, list[Track]]:
    own = OwnState(t, -18520.0 + 61.73 * t, 0.0, 0.0, 61.73)
    tr = Track(1, t, 18520.0 - 61.73 * t, 50.0, -61.73, 0.0, None, None, ())
    return own, [tr]


def test_a_solver_failure_flies_the_previous_plan_and_is_counted(monkeypatch):
    logic = _logic()
    d0 = logic.decide(*_head_on(150.0))  # 18.5 km apart, 150 s to the planned CPA: a threat
    assert logic.fallbacks == 0 and d0.info["status"].startswith("sqp_")
    monkeypatch.setattr(sqp_mod.daqp, "solve", lambda *a, **k: (np.zeros(a[0].shape[0]), 0.0, -1, {"lam": None}))
    d1 = logic.decide(*_head_on(151.0))
    assert logic.fallbacks == 1 and d1.info["status"].startswith("fallback:")
    np.testing.assert_allclose(d1.plan_u[:-1], d0.plan_u[1:])  # the previous plan, shifted


def test_horizon_is_a_setting_of_both_solvers():
    for solver in ("sqp", "ipopt"):
        logic = _logic(solver, horizon=240)
        d = logic.decide(*_head_on(150.0))
        assert d.info["status"] != "reference"
        assert d.plan_states.shape == (241, 3) and d.plan_u.shape == (240,)


def test_bad_solver_settings_are_refused_with_their_name():
    with pytest.raises(ValueError, match="solver"):
        MpcLogicConfig(solver="osqp")
    with pytest.raises(ValueError, match="ipopt"):
        MpcLogicConfig(variant="paper", solver="sqp")
    with pytest.raises(ValueError, match="horizon"):
        MpcLogicConfig(mpc=MpcParams(horizon=5, disk_constraints=False))
    with pytest.raises(ValueError, match="disk"):
        SqpSolver(MpcParams(disk_constraints=True), 61.7)


@pytest.fixture(scope="module")
def both_solvers():
    out = {}
    for solver in ("sqp", "ipopt"):
        # a whole paper encounter: with a shorter lead (t_cpa <= 200 s) both solvers' plans lose
        # well clear in the all-equipped crossings, a limit of the logic, not of the solver
        sc = paper_encounter(90, 120, "partial", delay="quick", logic_settings={"solver": solver})
        out[solver] = run_inprocess(sc)
    return out


def test_fast_path_flies_the_encounter_as_well_as_ipopt(both_solvers):
    rho = MpcParams().rho
    for solver, res in both_solvers.items():
        m = res.metrics
        assert not m.ldwc and not m.nmac and m.hmd_m >= rho, (solver, m)
        assert res.summary()["solver_fallbacks"] == 0
    a, b = both_solvers["sqp"].metrics.afd_m, both_solvers["ipopt"].metrics.afd_m
    assert a <= 1.05 * b, (a, b)


def test_the_world_records_a_solver_fallback(monkeypatch):
    calls = {"n": 0, "fail": False}
    real, real_solve = sqp_mod.daqp.solve, SqpSolver.solve

    def flaky(*a, **k):  # every QP of a failing step fails: blocked, explicit, and both in full
        if calls["fail"]:
            return np.zeros(a[0].shape[0]), 0.0, -1, {"lam": None}
        return real(*a, **k)

    def every_20th_step_fails(self, *a, **k):
        calls["n"] += 1
        calls["fail"] = calls["n"] % 20 == 0
        try:
            return real_solve(self, *a, **k)
        finally:
            calls["fail"] = False

    monkeypatch.setattr(sqp_mod.daqp, "solve", flaky)
    monkeypatch.setattr(SqpSolver, "solve", every_20th_step_fails)
    sc = paper_encounter(90, 120, "partial", t_cpa=150.0, duration=200.0)
    res = run_inprocess(sc)
    n = res.summary()["solver_fallbacks"]
    assert n > 0 and n == sum(1 for e in res.events if e["kind"] == "solver_fallback")
    assert not res.metrics.nmac


def _blocking_matrix(starts: np.ndarray, nf: int) -> np.ndarray:
    E = np.zeros((nf, starts.size))
    for b, (s0, s1) in enumerate(zip(starts, np.append(starts[1:], nf))):
        E[s0:s1, b] = 1.0
    return E


@pytest.mark.parametrize("i", [i for i, p in enumerate(PROBLEMS) if len(p["offsets"]) and np.isfinite(p["offsets"][:, 1:]).any()][:6])
def test_the_blocked_qp_is_the_full_qp_restricted_to_the_blocks(i):
    """Move blocking: the QP built in blocks (partial sums) equals E^T H E, E^T g, A E and the
    blocks' tightest bounds of the QP in every free control, at the same (unblocked) iterate."""
    p = PROBLEMS[i]
    x0, ref, q, n, h, fixed = _args(p)
    nfix = 0 if fixed is None else len(fixed)
    full = SqpSolver(p["params"], p["speed"], SqpSettings(block_len=1))
    blk = SqpSolver(p["params"], p["speed"], SqpSettings(block_len=4, block_fine=7))
    u = np.clip(p["warm_u"] + 0.2 * DEG * np.sin(np.arange(len(p["warm_u"]))), -2 * DEG, 2 * DEG)  # not block-constant
    rows = full._rows(q, n, h)
    assert rows is not None
    c, s = np.cos(ref[:, 2]), np.sin(ref[:, 2])
    _, _, model = full._merit(x0, u, ref, c, s, rows)
    lam = None if rows is None else -np.linspace(0.1, 1.0, rows[0].size)  # some multipliers: the curvature term
    Hf, gf, lof, hif, Af, rf, stf, _ = full._qp(u, nfix, model, c, s, rows, lam)
    Hb, gb, lob, hib, Ab, rb, stb, _ = blk._qp(u, nfix, model, c, s, rows, lam)
    starts = blk._structure(nfix)["starts"]
    assert starts.size < gf.size / 2
    E = _blocking_matrix(starts, gf.size)
    np.testing.assert_allclose(Hb, E.T @ Hf @ E, rtol=1e-10, atol=1e-12 * np.abs(Hf).max())
    np.testing.assert_allclose(gb, E.T @ gf, rtol=1e-10, atol=1e-12 * np.abs(gf).max())
    np.testing.assert_allclose(Ab, Af @ E, rtol=1e-10, atol=1e-14)
    np.testing.assert_array_equal(rb, rf)
    np.testing.assert_array_equal(stb, stf)
    for b, (s0, s1) in enumerate(zip(starts, np.append(starts[1:], gf.size))):
        assert lob[b] == lof[s0:s1].max() and hib[b] == hif[s0:s1].min()


def test_the_blocked_converged_plan_costs_about_what_ipopts_does():
    """One problem at a time, blocking restricts the step, so a converged blocked plan may cost more
    than the full problem's optimum. Measured on the 32 stored problems (20 fine, then blocks of 4):
    median 0.0 %, 90th percentile 0.3 %, largest 18 % (two problems where a new conflict needs
    fine turns late in the horizon; the next steps re-plan them). The closed-loop check is the 48
    deterministic runs (agent/sqp.py, SqpSettings) and the encounter test above."""
    gaps = []
    for p in PROBLEMS:
        x0, ref, q, n, h, fixed = _args(p)
        fast = _sqp(p, max_iter=40, step_tol_deg=1e-3, block_len=4, block_fine=20)
        sol = fast.solve(x0, ref, q, n, h, fixed)
        assert sol.success, sol.status
        c_fast = fast.objective(x0, sol.u, ref, q, n, h)
        c_ipopt = fast.objective(x0, p["ipopt_u"], ref, q, n, h)
        gaps.append(c_fast / c_ipopt - 1.0 if c_ipopt > 1e-9 else 0.0)
    gaps = np.array(gaps)
    assert np.sum(gaps <= 0.01) >= 28 and gaps.max() <= 0.25, np.round(np.sort(gaps), 3)


def test_a_failing_blocked_qp_is_solved_in_full(monkeypatch):
    """DAQP may cycle on the blocked QP (nearly parallel side rows): that step's QPs are then solved
    in every free control, counted, and the step succeeds."""
    p = next(p for p in PROBLEMS if len(p["offsets"]) and np.isfinite(p["offsets"][:, 1:]).any())
    x0, ref, q, n, h, fixed = _args(p)
    nf = len(p["warm_u"]) - (0 if fixed is None else len(fixed))
    real = sqp_mod.daqp.solve

    def cycles_when_blocked(H, *a, **k):
        if H.shape[0] < nf:
            return np.zeros(H.shape[0]), 0.0, -2, {"lam": None}
        return real(H, *a, **k)

    monkeypatch.setattr(sqp_mod.daqp, "solve", cycles_when_blocked)
    s = _sqp(p)
    sol = s.solve(x0, ref, q, n, h, fixed)
    assert sol.success and s.full_qp_retries == 1, sol.status
    monkeypatch.setattr(sqp_mod.daqp, "solve", real)
    ok = _sqp(p).solve(x0, ref, q, n, h, fixed)
    assert s.objective(x0, sol.u, ref, q, n, h) <= s.objective(x0, ok.u, ref, q, n, h) * 1.05


@pytest.mark.parametrize("i", range(0, 32, 3))
@pytest.mark.parametrize("block_len", [1, 4])
def test_the_compiled_loops_build_the_numpy_qp(i, block_len):
    """agent/sqp_kernels.py against the NumPy expressions it replaces (SqpSettings.compiled=False):
    the objective, the slacks, the rollout and every piece of the QP, with and without side rows,
    multipliers and fixed controls, blocked and in full."""
    p = PROBLEMS[i]
    x0, ref, q, n, h, fixed = _args(p)
    nfix = 0 if fixed is None else len(fixed)
    fast = SqpSolver(p["params"], p["speed"], SqpSettings(block_len=block_len, compiled=True))
    ref_ = SqpSolver(p["params"], p["speed"], SqpSettings(block_len=block_len, compiled=False))
    u = np.clip(p["warm_u"] + 0.2 * DEG * np.sin(np.arange(len(p["warm_u"]))), -2 * DEG, 2 * DEG)
    rows = fast._rows(q, n, h)
    c, s = np.cos(ref[:, 2]), np.sin(ref[:, 2])
    f1, sl1, m1 = fast._merit(x0, u, ref, c, s, rows)
    f0, sl0, m0 = ref_._merit(x0, u, ref, c, s, rows)
    assert f1 == pytest.approx(f0, rel=1e-12)
    np.testing.assert_allclose(sl1, sl0, rtol=1e-12, atol=1e-15)
    for a1, a0 in zip(m1, m0):
        np.testing.assert_allclose(a1, a0, rtol=1e-12, atol=1e-9)
    lam = None if rows is None else -np.linspace(0.1, 1.0, rows[0].size)
    for lam_ in (None, lam):
        q1 = fast._qp(u, nfix, m0, c, s, rows, lam_)
        q0 = ref_._qp(u, nfix, m0, c, s, rows, lam_)
        for k, (a1, a0) in enumerate(zip(q1[:7], q0[:7])):
            if a0 is None:
                assert a1 is None
                continue
            scale = np.abs(a0).max(initial=0.0)
            np.testing.assert_allclose(a1, a0, rtol=1e-9, atol=1e-12 * scale, err_msg=f"QP piece {k}")
        for a1, a0 in zip(q1[7] or (), q0[7] or ()):
            np.testing.assert_allclose(a1, a0, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("i", range(32))
def test_the_compiled_solver_solves_as_the_numpy_one(i):
    """The whole step, compiled loops against the NumPy reference, from the same warm start: the
    same status and iterations, and the same plan (rounding apart) on every stored problem."""
    p = PROBLEMS[i]
    args = _args(p)
    sols = [_sqp(p, compiled=c, max_iter=3).solve(*args) for c in (True, False)]
    assert sols[0].success and sols[1].success
    assert (sols[0].status, sols[0].iterations) == (sols[1].status, sols[1].iterations)
    np.testing.assert_allclose(sols[0].u, sols[1].u, rtol=0, atol=1e-6 * DEG)
    assert sols[0].cost == pytest.approx(sols[1].cost, rel=1e-8)


def test_the_compiled_working_set_flags_and_rate_check_are_the_numpy_ones():
    """sense_flags is _sense, and rate_rows_violated is _rates_violated's NumPy test, exactly,
    on random multipliers and on rate rows near, at and beyond their limits."""
    from agent import sqp, sqp_kernels

    rng = np.random.default_rng(11)
    for _ in range(300):
        lam = rng.normal(size=int(rng.integers(0, 60))) * (rng.random() < 0.9)
        lam[rng.random(lam.size) < 0.4] = 0.0
        assert np.array_equal(sqp_kernels.sense_flags(lam), sqp._sense(lam))
        n = int(rng.integers(2, 30))
        D = np.diff(np.eye(n), axis=0)[:int(rng.integers(0, n))]
        dz = rng.normal(size=n)
        step = D @ dz
        dlo = step - rng.choice([-1e-3, 0.0, 1e-9, 0.5], size=step.size)
        dhi = step + rng.choice([-1e-3, 0.0, 1e-9, 0.5], size=step.size)
        din = rng.random(step.size) < 0.5
        out = ~din
        want = bool(((D[out] @ dz < dlo[out] - 1e-6) | (D[out] @ dz > dhi[out] + 1e-6)).any())
        assert sqp_kernels.rate_rows_violated(D, dlo, dhi, din, dz, 1e-6) == want
