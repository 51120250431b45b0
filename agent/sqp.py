"""The fast path of the default (sided) MPC: eq. (2) with half-plane side rows, solved by SQP.

What is solved each step. The same problem as ``agent.mpc.MpcSolver`` builds for IPOPT with
``disk_constraints=False`` (same objective, same scaling, same soft side rows), condensed to its
real unknowns: the free turn rates u_k (the leading controls already on their way are fixed). The
states are not unknowns: they are the exact rollout of the unicycle, so every iterate is a flyable
plan.

Method. Sequential quadratic programming. At the current controls the rollout, the residuals of
the least-squares objective and their Jacobians (closed form: positions are cumulative sums of the
headings) are computed; the Hessian is Gauss-Newton plus the convex part of the second-order term
(``_qp``); the side rows are linearised in the controls. The QP is solved by DAQP (dual active
set) without slack variables (``_solve_qp_substituted``), on the rows near activity only; the
step is accepted by a backtracking line search on the exact soft-constrained objective (an exact
penalty). By default one iteration is made per step (a real-time iteration): the plan converges
over successive steps. A fixed point satisfies the NLP's KKT conditions, so a converged plan is a
local optimum of the IPOPT build's problem.

Warm start: the previous step's plan shifted by one (last control repeated), as for IPOPT, and its
final active set moved one step earlier as DAQP's initial working set.
Failure: a QP that DAQP cannot solve (in both forms) or a non-finite value returns
``success=False``; the MPC logic then flies its previous plan shifted (``info['fallback']``) and
the world counts it.
Sizing: rows exist only for intruder slots and steps with a finite side offset; no conflict means
no rows, and the QP is box-bounded only.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import daqp
import numpy as np

from agent import sqp_kernels
from agent.mpc import DEG, KM, OBJ_SCALE, MpcParams, MpcSolution, default_weights
from bus_schemas.logic_settings import SIDED_TURN_ACCEL_DEG

STATUS_CONVERGED = "sqp_converged"  # the last step moved no turn rate by more than step_tol_deg
STATUS_ITERATION_LIMIT = "sqp_iteration_limit"  # max_iter reached: the plan is flyable and better than the warm start
STATUS_NO_DESCENT = "sqp_no_descent"
QP_INF = 1e30  # DAQP's infinity for an absent bound
# DAQP exit flags with a usable primal solution (daqp/include/constants.h: 1 optimal, 2 soft optimal)
DAQP_OK = (1, 2)
DAQP_INFEASIBLE = -1
EXPLICIT_ROUNDS = 20  # QP solves of the explicit-slack form while rows or slacks join


@dataclass(frozen=True)
class SqpSettings:
    """Settings of the fast path (ours: chosen on the paper grid and tests/data/mpc_problems.npz)."""

    # Iterations per step, real-time style (Diehl et al.): the first QP starts from the shifted
    # previous plan; more iterations are made only while a step still moves some turn rate by
    # more than step_tol_deg (a new conflict, a side switch), up to max_iter. In steady flight one
    # iteration a step, so the plan converges over successive steps. With one iteration only, a
    # conflict that starts 150 s before the closest approach ended 11 % inside rho (HMD 2976 m,
    # IPOPT 3311 m); with these settings the plan matched IPOPT's (tests/test_encounters.py).
    # Logic parameters sqp_max_iter / sqp_step_tol_deg; (40, 0.001) solves each step to convergence.
    max_iter: int = 3
    step_tol_deg: float = 1.0  # deg/s: no further iteration once no turn rate moves more than this
    decrease_tol: float = 1e-10  # converged when the QP model predicts less relative decrease than this
    ls_steps: int = 8  # backtracking halvings of the step before the iteration gives up
    armijo: float = 1e-4  # sufficient decrease, as a share of the QP model's predicted decrease
    qp_iter_limit: int = 2000  # DAQP active-set iterations per QP
    max_qp_rounds: int = 3  # QP solves per SQP iteration while steps switch soft/hard (then the step is taken)
    screen_km: float = 0.1  # a side row farther than this from active at the current iterate starts outside the QP
    row_tol_km: float = 1e-6  # an omitted row that the QP step violates by more than this (1 mm) joins it
    rate_screen_deg: float = 0.25  # deg/s: a rate row farther than this from its limit starts outside the QP
    rate_tol_deg: float = 1e-9  # deg/s: an omitted rate row the QP step violates by more than this joins it
    exact_hessian: bool = True  # add the convex part of the second-order term to Gauss-Newton
    multiplier_curvature: bool = True  # include the side rows' curvature (multiplier-weighted) in the Hessian
    # Move blocking of the QP's step (ours; Cagienard et al. 2007, "Move blocking strategies in
    # receding horizon control"): the first block_fine free turn rates move one by one, every later
    # one in blocks of block_len steps that share one change per iteration. The plan itself keeps
    # its per-step rates (the shifted warm start, the route's turns): blocking restricts the steps,
    # not the plan. 1 = no blocking (each iteration's QP in all N free rates). DAQP's set-up is
    # dense, O(rows x unknowns^2): 116 unknowns cost it 2-3 ms per QP on this machine, 44 (20 fine,
    # then 4) about 0.15 ms. In the 48 deterministic runs (the same sitting) blocking kept LDWC 0,
    # NMAC 0 and the smallest HMD (3363.6 m), moved each row's mean AFD by -0.7 % to +0.3 %, and cut
    # the solve time to 0.41 of the unblocked (run wall 0.55). Logic parameters sqp_block_fine /
    # sqp_block_len.
    block_fine: int = 20
    block_len: int = 4
    # Coarser blocks far out (ours): from the free control block_far on, blocks of block_far_len, so
    # a long horizon (the cost "afd" looks to the end of the conflict and the way back) costs the QP
    # few more unknowns than the paper's 2 minutes. 0: no far blocks.
    block_far: int = 0
    block_far_len: int = 10
    # The rollout, the objective and the QP's derivatives by the compiled loops of
    # agent/sqp_kernels.py (the same formulas; tests/test_sqp.py checks them against the NumPy
    # expressions below, which False selects). Measured: benchmarks/bench_mpc.py.
    compiled: bool = True


class SqpSolver:
    """SQP for the sided MPC, with the interface of ``agent.mpc.MpcSolver``."""

    def __init__(self, params: MpcParams, speed: float, settings: SqpSettings = SqpSettings()):
        if params.disk_constraints:
            raise ValueError("the SQP fast path solves the sided MPC (half-plane rows); the disk "
                             "constraint of eq. (2c) (variant 'paper') needs solver 'ipopt'")
        self.p, self.speed, self.s = params, float(speed), settings
        N, dt = params.horizon, params.dt
        self.N = N
        k = np.arange(N + 1)[:, None]
        l_ = np.arange(N)[None, :]
        # d sigma_k / d u_l = dt for l < k; positions at k depend on the headings sigma_{l+1..k-1}
        self._T = dt * (k > l_).astype(float)  # (N+1, N)
        # Weights per step of the along-track, cross-track and heading residuals (per m^2, m^2,
        # rad^2; scaled as in agent.mpc), default_weights(): eq. (2)'s tracking cost, or the AFD cost
        self._defaults = default_weights(params, self.speed)
        self._wa, self._wb, self._wh = self._defaults
        self._r = params.r / OBJ_SCALE  # per (rad/s)^2
        D = np.diff(np.eye(N), axis=0)  # (N-1, N): u_k - u_{k-1}, k = 1..N-1
        self._DtD = D.T @ D
        self._umax = params.max_turn_rate
        # the largest change of u between steps (rad/s), or None: no rate rows
        self._du = None if params.max_turn_accel is None else params.max_turn_accel * dt
        self._warm: np.ndarray | None = None  # previous plan's controls (rad/s)
        self._active = None  # the last QP's active set, by horizon step, to warm-start the next step's
        self._structures: dict[tuple, dict] = {}
        self._hh_key, self._hh = None, None  # the last heading Hessian (_heading_hessian) and its key
        self.last_rows = 0  # side rows of the last problem (before screening)
        self.full_qp_retries = 0  # steps whose blocked QP failed and were solved in full
        if settings.compiled:
            warm_up_kernels()

    # -- warm starts (same interface as MpcSolver) ---------------------------------------------
    def reset(self) -> None:
        self._warm = None
        self._active = None

    def save_warm(self):
        return None if self._warm is None else self._warm.copy()

    def restore_warm(self, warm) -> None:
        self._warm = warm

    # -- model ---------------------------------------------------------------------------------
    def _rollout(self, x0: np.ndarray, u: np.ndarray):
        dt, v = self.p.dt, self.speed
        sig = x0[2] + np.concatenate(([0.0], np.cumsum(u * dt)))
        cs, sn = np.cos(sig), np.sin(sig)
        x = x0[0] + np.concatenate(([0.0], np.cumsum(v * dt * cs[:-1])))
        y = x0[1] + np.concatenate(([0.0], np.cumsum(v * dt * sn[:-1])))
        return sig, cs, sn, x, y

    def _merit(self, x0, u, ref, c_ref, s_ref, rows):
        """Exact objective (scaled, as IPOPT's f) of controls ``u`` and its side slacks (km)."""
        p = self.p
        if self.s.compiled:
            kk, nx, ny, qx, qy, h = _NO_ROWS if rows is None else rows[:6]
            f, slack, sig, x, y, a, b, es = sqp_kernels.merit(
                x0[0], x0[1], x0[2], u, p.dt, self.speed, ref[:, 0], ref[:, 1], ref[:, 2], c_ref, s_ref,
                self._wa, self._wb, self._wh, self._r, kk, nx, ny, qx, qy, h, p.side_slack_weight, p.side_slack_l1)
            return f, slack, (sig, x, y, a, b, es)
        sig, _, _, x, y = self._rollout(x0, u)
        ex, ey = x - ref[:, 0], y - ref[:, 1]
        a = c_ref * ex + s_ref * ey
        b = c_ref * ey - s_ref * ex
        es = sig - ref[:, 2]
        f = float(self._wa @ (a * a) + self._wb @ (b * b) + self._wh @ (es * es) + self._r * np.sum(np.diff(u) ** 2))
        slack = self._slacks(x, y, rows)
        f += float(p.side_slack_weight * slack @ slack + p.side_slack_l1 * slack.sum())
        return f, slack, (sig, x, y, a, b, es)

    def _slacks(self, x, y, rows):
        """Per-step slack (km) the side rows need at positions x, y: max(0, h - n.(p - q))."""
        slack = np.zeros(self.N)
        if rows is None:
            return slack
        kk, nx, ny, qx, qy, h, _ = rows
        viol = (h - (nx * (x[kk] - qx) + ny * (y[kk] - qy))) / KM
        np.maximum.at(slack, kk - 1, np.maximum(viol, 0.0))
        return slack

    # -- solving -------------------------------------------------------------------------------
    def solve(self, x0, ref, intruders, normals=None, offsets=None, fixed_u=None, init_u=None,
              weights=None) -> MpcSolution:
        """As ``MpcSolver.solve``: state ``x0`` (m, m, rad), reference (N+1, 3), intruder
        predictions (m, N+1, 2), side normals (m, 2) and offsets (m, N+1) in m (NaN = no row),
        leading controls held fixed and an initial guess (rad/s). ``weights``: this step's along-,
        cross-track and heading weights (``afd_weights``); None: ``default_weights``."""
        t_start = time.perf_counter()
        s, N = self.s, self.N
        self._set_weights(weights)
        x0 = np.asarray(x0, dtype=float)
        ref = np.asarray(ref, dtype=float)
        umax = self._umax
        nfix = 0 if fixed_u is None else min(len(fixed_u), N)
        if self._warm is not None:
            u = np.concatenate((self._warm[1:], self._warm[-1:]))
        elif init_u is not None:
            u = np.asarray(init_u, dtype=float)[:N].copy()
        else:
            u = np.zeros(N)
        if nfix:
            u[:nfix] = np.asarray(fixed_u[:nfix], dtype=float)
        u = np.minimum(np.maximum(u, -umax), umax)  # np.clip, without its overhead
        if self._du is not None:  # start from a plan within the rate limit: every iterate stays so
            u = sqp_kernels.rate_feasible(u, max(nfix, 1), self._du, umax, nfix + self.p.turn_accel_steps)
        rows = self._rows(intruders, normals, offsets)
        c_ref, s_ref = np.cos(ref[:, 2]), np.sin(ref[:, 2])
        full = False
        st = self._structure(nfix, full)
        blocks = st["starts"], st["lens"]
        ws = self._working_set(nfix, rows, blocks)
        self.last_rows = 0 if rows is None else int(rows[0].size)

        status, ok, it = STATUS_CONVERGED, True, 0
        f, slack, model = self._merit(x0, u, ref, c_ref, s_ref, rows)
        for it in range(1, s.max_iter + 1):
            qp = self._qp(u, nfix, model, c_ref, s_ref, rows, ws.get("lam_r"), full)
            dz, predicted, failure, _ = self._solve_qp(qp, ws, slack)
            if dz is None and not full and blocks[0].size < N - nfix:
                # DAQP can cycle or hit its iteration limit on the blocked QP, whose side rows are
                # nearly parallel (120 rows in 44 unknowns): solve this step's QPs in full instead
                # (counted; 1 step in the 848 runs of the 2026-12-17 table needed it)
                self.full_qp_retries += 1
                full = True
                st = self._structure(nfix, full)
                blocks = st["starts"], st["lens"]
                ws = self._working_set(nfix, rows, blocks)
                qp = self._qp(u, nfix, model, c_ref, s_ref, rows, None, full)
                dz, predicted, failure, _ = self._solve_qp(qp, ws, slack)
            if dz is None:
                status, ok = failure, False
                break
            if predicted <= s.decrease_tol * max(1.0, abs(f)):
                break  # the QP finds no decrease worth a step: converged
            d = np.repeat(dz, blocks[1]) * DEG  # deg/s -> rad/s, per step
            alpha, accepted = 1.0, False
            for _ in range(s.ls_steps):
                u_try = u.copy()
                u_try[nfix:] = np.minimum(np.maximum(u[nfix:] + alpha * d, -umax), umax)
                f_try, slack_try, model_try = self._merit(x0, u_try, ref, c_ref, s_ref, rows)
                if f_try <= f - s.armijo * alpha * predicted:
                    accepted = True
                    break
                alpha *= 0.5
            if not accepted:
                status = STATUS_NO_DESCENT  # no decrease along the step: stationary within precision
                break
            u, f, slack, model = u_try, f_try, slack_try, model_try
            if alpha * float(np.max(np.abs(dz), initial=0.0)) < s.step_tol_deg:
                break
        else:
            status = STATUS_ITERATION_LIMIT  # the last iterate is a flyable plan, better than the warm start
        if not np.isfinite(f):
            ok, status = False, "non-finite objective"
        self._active = self._shift_memory(ws, nfix, rows, blocks) if ok else None
        if ok:
            self._warm = u.copy()
        sig, x, y = model[0], model[1], model[2]
        return MpcSolution(
            u=u, states=np.stack([x, y, sig], axis=1), slack_m2=np.zeros(N), side_slack_m=slack * KM,
            cost=f * OBJ_SCALE, success=ok, status=status, iterations=it,
            solve_time_s=time.perf_counter() - t_start)

    def _set_weights(self, weights) -> None:
        wa, wb, wh = self._defaults if weights is None else weights
        if not (len(wa) == len(wb) == len(wh) == self.N + 1):
            raise ValueError(f"weights need {self.N + 1} values per residual, got {len(wa)}, {len(wb)}, {len(wh)}")
        self._wa, self._wb = np.ascontiguousarray(wa, dtype=float), np.ascontiguousarray(wb, dtype=float)
        self._wh = np.ascontiguousarray(wh, dtype=float)

    def objective(self, x0, u, ref, intruders, normals=None, offsets=None, weights=None) -> float:
        """The exact objective (as ``MpcSolution.cost``) of controls ``u`` (rad/s) on a problem."""
        self._set_weights(weights)
        ref = np.asarray(ref, dtype=float)
        rows = self._rows(intruders, normals, offsets)
        f, _, _ = self._merit(np.asarray(x0, float), np.asarray(u, float), ref, np.cos(ref[:, 2]),
                              np.sin(ref[:, 2]), rows)
        return f * OBJ_SCALE

    def _rows(self, intruders, normals, offsets):
        """Side rows with a finite offset, as flat arrays (step k, normal, intruder position,
        offset m, slot j), or None: no rows for empty slots or inactive steps."""
        if intruders is None or normals is None or offsets is None or len(intruders) == 0:
            return None
        off = np.asarray(offsets, dtype=float)
        q = np.asarray(intruders, dtype=float)
        nrm = np.asarray(normals, dtype=float)
        act = np.isfinite(off)
        act[:, 0] = False  # k = 0 is the measured state: no decision there (as in agent.mpc)
        j, kk = np.nonzero(act)
        if kk.size == 0:
            return None
        j, kk = np.ascontiguousarray(j), np.ascontiguousarray(kk)  # one compiled signature (sqp_kernels)
        return kk, nrm[j, 0], nrm[j, 1], q[j, kk, 0], q[j, kk, 1], off[j, kk], j

    # -- the QP and its working set ------------------------------------------------------------
    def _blocks(self, nf: int, full: bool = False):
        """Move blocks of ``nf`` free controls: (first index of each block, its length); ``full``:
        one control a block."""
        s = self.s
        fine = nf if s.block_len <= 1 or full else min(s.block_fine, nf)
        far = nf if full or s.block_far <= fine else min(s.block_far, nf)
        far = fine + (far - fine) // max(s.block_len, 1) * max(s.block_len, 1)  # where a whole mid block ends
        starts = np.concatenate([np.arange(fine), np.arange(fine, far, max(s.block_len, 1)),
                                 np.arange(far, nf, max(s.block_far_len, 1))]).astype(np.intp)
        return starts, np.diff(np.append(starts, nf))

    def _working_set(self, nfix, rows, blocks):
        """DAQP working-set flags for the u bounds (by move block), the slack bounds (by step) and
        every side row, started from the previous step's final set moved one step earlier; and
        the rows in the QP."""
        N, nr = self.N, 0 if rows is None else rows[0].size
        su = np.zeros(blocks[0].size, dtype=np.int32)
        ss = np.zeros(N, dtype=np.int32)
        sr = np.zeros(nr, dtype=np.int32)
        sd = np.zeros(self._n_rate_rows(nfix), dtype=np.int32)
        if self._active is not None:
            pu, pss, pr, _, pd = self._active
            su[:] = pu[nfix + blocks[0]]  # a block's flag is its first step's
            ss[:] = pss
            if sd.size:
                sd[:] = pd[nfix + 1:nfix + 1 + sd.size]
            if nr and pr is not None:  # flags by (slot, step); a slot the last step did not have has none
                j, kk = rows[6], rows[0]
                known = j < pr.shape[0]
                sr[known] = pr[j[known], kk[known]]
        slk = np.zeros(N, dtype=bool) if self._active is None else self._active[3].copy()
        return {"u": su, "s": ss, "r": sr, "d": sd, "in": sr != 0, "slk": slk, "pos": slk.copy(), "lam_r": None}

    def _shift_memory(self, ws, nfix, rows, blocks):
        """The final working set keyed by horizon step, moved one step earlier for the next solve."""
        N = self.N
        pu = np.zeros(N, dtype=np.int32)  # pu[k] = the flag of step k + 1 (the last step's: 0)
        pu[max(nfix - 1, 0):N - 1] = np.repeat(ws["u"], blocks[1])[max(1 - nfix, 0):]
        pd = np.zeros(N, dtype=np.int32)  # rate rows by the step of their later control, moved
        nd = ws["d"].size
        if nd:
            pd[nfix:nfix + nd] = ws["d"]
        pr = None  # side-row flags by (intruder slot, step), moved one step earlier
        if rows is not None:
            pr = np.zeros((int(rows[6].max()) + 1, N + 1), dtype=np.int32)
            on = (ws["r"] != 0) & (rows[0] > 1)
            pr[rows[6][on], rows[0][on] - 1] = ws["r"][on]
        slk = np.zeros(N, dtype=bool)  # steps whose slack ended positive
        slk[:-1] = ws["pos"][1:]
        ps = np.zeros(N, dtype=ws["s"].dtype)
        ps[:-1] = ws["s"][1:]
        return pu, ps, pr, slk, pd

    def _solve_qp(self, qp, ws, slack):
        """Solve one SQP iteration's QP with no slack variable (``_solve_qp_substituted``); should
        DAQP fail on that form, the QP with explicit slack variables (``_solve_qp_explicit``)."""
        out = self._solve_qp_substituted(qp, ws, slack)
        if out[0] is None and qp[4] is not None:  # DAQP failed on it: the QP with explicit slacks
            out2 = self._solve_qp_explicit(qp, ws, slack)
            return out2[0], out2[1], out2[2], out[3] + out2[3]
        return out

    def _solve_qp_substituted(self, qp, ws, slack):
        """The soft QP with each step's shared slack eliminated.

        A step whose rows are violated at the current iterate is *soft*: its slack is
        ``S = rhs_p - A_p du`` for its most violated row p, substituted into the objective
        (``w2 S^2 + w1 S``), with ``A_p du <= rhs_p`` (S >= 0) and, for its other rows r,
        ``(A_r - A_p) du >= rhs_r - rhs_p`` (S covers them too). Every other step is *hard*:
        ``A_r du >= rhs_r``. This QP has only the free controls as variables, and du = 0 is
        feasible. Switches, each keeping the last solution feasible: a soft step whose S reaches
        0 becomes hard; a hard step whose rows' multipliers exceed w1 becomes soft (below w1 a
        zero slack is optimal, so the hard rows give the soft QP's solution). Omitted rows that
        the solution violates join. Ends when nothing changes (then it is the full soft QP's
        solution), or after ``max_qp_rounds`` solves (then its step is still a descent step)."""
        p, s, N = self.p, self.s, self.N
        Hd, gd, lo, hi, Ar, rhs, step, rate = qp
        nf = gd.size
        self._screen_rates(rate, ws)
        w1, w2 = p.side_slack_l1, p.side_slack_weight
        if Ar is None:
            solves = 0
            while True:
                solves += 1
                Ad, dlo, dhi, di = _rate_rows(rate, nf, ws)
                z, _, flag, info = daqp.solve(Hd, gd, Ad, np.concatenate([hi, dhi]), np.concatenate([lo, dlo]),
                                              np.concatenate([ws["u"], ws["d"][di]]), iter_limit=s.qp_iter_limit)
                if flag not in DAQP_OK or not np.all(np.isfinite(z)):
                    return None, 0.0, f"QP_failed_daqp_{flag}", solves
                flags = self._sense(np.asarray(info["lam"]))
                ws["u"] = flags[:nf]
                _keep_rate_flags(ws, di, flags[nf:])
                if not self._rates_violated(rate, ws, z):
                    return z, float(-(gd @ z + 0.5 * z @ (Hd @ z))), "", solves
        ws["in"] |= (slack[step] - rhs) <= s.screen_km  # rows near activity at du = 0 (and the warm set)
        soft = slack > 0.0  # by step
        primary = np.full(N, -1)  # the row whose violation is the step's slack
        solves = 0
        compiled = s.compiled
        while True:
            solves += 1
            idx = np.nonzero(ws["in"])[0]
            value = rhs if ws.get("load") is None else ws["load"]
            if compiled:
                st, is_prim, A, b, bl, bu, sense_r = sqp_kernels.soft_rows(
                    idx, step, soft, primary, Ar, rhs, value, ws["r"], QP_INF)
            else:
                st, is_soft, is_prim, sec, A, b, bl, bu, sense_r = self._soft_rows(idx, step, soft, primary, Ar, rhs, value, ws)
            Ap, bp = A[is_prim], b[is_prim]
            H = Hd + (2.0 * w2) * (Ap.T @ Ap) if Ap.size else Hd
            g = gd - (Ap.T @ (2.0 * w2 * bp + w1)) if Ap.size else gd
            Ad, dlo, dhi, di = _rate_rows(rate, nf, ws)
            nd = di.size
            sense = np.concatenate([ws["u"], ws["d"][di], sense_r]).astype(np.int32)
            z, _, flag, info = daqp.solve(H, g, np.vstack([Ad, A]), np.concatenate([hi, dhi, bu]),
                                          np.concatenate([lo, dlo, bl]), sense, iter_limit=s.qp_iter_limit)
            if flag not in DAQP_OK or not np.all(np.isfinite(z)):
                return None, 0.0, f"QP_failed_daqp_{flag}", solves
            lam = np.asarray(info["lam"])
            flags = self._sense(lam)
            ws["u"] = flags[:nf]
            _keep_rate_flags(ws, di, flags[nf:nf + nd])
            lr, rf = lam[nf + nd:], flags[nf + nd:]  # the side rows'
            if compiled:
                S_step, lam_r, again, joined = sqp_kernels.soft_rows_after(
                    lr, rf, z, idx, st, is_prim, A, b, N, soft, primary, ws["r"], ws["in"], Ar, rhs, step,
                    w1, w2, s.row_tol_km)
            else:
                S_step, lam_r, again, joined = self._soft_rows_after(
                    lr, rf, z, idx, st, is_soft, is_prim, sec, Ap, bp, soft, primary, ws, Ar, rhs, step)
            ws["lam_r"] = lam_r
            ws["load"] = np.abs(lam_r)
            rate_viol = self._rates_violated(rate, ws, z)
            again |= rate_viol
            if not again:
                break
            if solves >= s.max_qp_rounds and not joined and not rate_viol:
                # Not settled: z solves the QP restricted to this classification, so it is
                # feasible for the soft QP and decreases its model; the next SQP iteration
                # classifies the steps again at the new iterate.
                break
            if solves >= 4 * s.max_qp_rounds:
                return None, 0.0, "QP rows did not settle", solves
        pen_now = w2 * slack @ slack + w1 * slack.sum()
        pen_new = w2 * S_step @ S_step + w1 * S_step.sum()
        predicted = -(gd @ z + 0.5 * z @ (Hd @ z)) + pen_now - pen_new
        ws["s"][:] = 0
        return z, float(predicted), "", solves

    def _soft_rows(self, idx, step, soft, primary, Ar, rhs, value, ws):
        """NumPy form of ``sqp_kernels.soft_rows`` (SqpSettings.compiled=False): primaries picked,
        the included rows written against their step's slack, and DAQP's warm flags for them (kept
        in the hard form, 3: the row is tight; a soft step's primary is tight when its slack is 0,
        which is the upper bound of A_p du <= rhs_p, flag 1). Without warm flags, sensor noise that
        makes touching rows violated at du = 0 (all soft) started DAQP cold: ~400 iterations,
        16-20 ms per QP."""
        st = step[idx]
        # primaries: the most violated included row of each soft step (at du = 0 or, after a
        # switch to soft, the most loaded row); kept while the step stays soft
        _pick_primaries(idx, st, soft, primary, value)
        is_soft = soft[st]
        is_prim = is_soft & (primary[st] == idx)
        A = Ar[idx].copy()
        b = rhs[idx].copy()
        sec = is_soft & ~is_prim
        A[sec] -= Ar[primary[st[sec]]]
        b[sec] -= rhs[primary[st[sec]]]
        bl = np.where(is_prim, -QP_INF, b)
        bu = np.where(is_prim, b, QP_INF)
        prev = ws["r"][idx]
        sense_r = np.where(is_prim, np.where(prev != 0, 1, 0), prev)
        return st, is_soft, is_prim, sec, A, b, bl, bu, sense_r

    def _soft_rows_after(self, lr, rf, z, idx, st, is_soft, is_prim, sec, Ap, bp, soft, primary, ws, Ar, rhs, step):
        """NumPy form of ``sqp_kernels.soft_rows_after``: slacks, multipliers, flags, switches."""
        N, w1, w2 = self.N, self.p.side_slack_l1, self.p.side_slack_weight
        # multipliers as in the explicit-slack QP (<= 0 on active rows): a soft step's rows
        # share -(2 w2 S + w1); a secondary row carries its own, the primary the rest
        S_step = np.zeros(N)
        S_step[st[is_prim]] = np.maximum(bp - Ap @ z, 0.0)
        lam_r = np.zeros(rhs.size)
        lam_r[idx[~is_soft]] = lr[~is_soft]
        lam_r[idx[sec]] = lr[sec]
        tot = np.zeros(N)
        np.add.at(tot, st[sec], lr[sec])
        pk = st[is_prim]
        lam_r[idx[is_prim]] = -(2.0 * w2 * S_step[pk] + w1) - tot[pk]
        ws["r"][:] = 0
        ws["r"][idx] = np.where(is_prim, np.where(rf != 0, 3, 0), rf).astype(np.int32)
        again = False
        # soft steps whose slack reached 0 (S >= 0 active) become hard
        done_soft = is_prim & (lr > 0.0)
        if done_soft.any():
            soft[st[done_soft]] = False
            primary[st[done_soft]] = -1
            again = True
        # hard steps whose rows carry more than w1 become soft
        hard = ~is_soft
        if hard.any():
            need = _overloaded_steps(st[hard], lr[hard], w1, N) & ~soft
            if need.any():
                soft |= need
                again = True
        viol = self._violated_omitted(ws, Ar, rhs, step, z, S_step)
        if viol.any():
            ws["in"] |= viol
        return S_step, lam_r, again or bool(viol.any()), bool(viol.any())

    def _solve_qp_explicit(self, qp, ws, slack):
        """Solve one SQP iteration's QP exactly, with explicit slack variables, on as small a QP as it takes.

        Rows: only side rows near activity at the current iterate (and the warm working set) are
        in the QP; an omitted row that the solution violates joins, and the QP is solved again.
        Slacks: a step gets a slack variable only if it needs one (its slack is positive now, or
        the QP is infeasible without, or its rows' multipliers exceed the slack's L1 weight: below
        that weight a zero slack is optimal, so the hard row gives the soft QP's solution).
        Returns (du in deg/s or None, the model's predicted decrease, failure status, QP solves)."""
        p, s, N = self.p, self.s, self.N
        Hd, gd, lo, hi, Ar, rhs, step, rate = qp
        nf = gd.size
        self._screen_rates(rate, ws)
        if Ar is not None:  # rows nearly active at the current iterate (du = 0, its own slacks)
            ws["in"] |= (slack[step] - rhs) <= s.screen_km
            ws["slk"] |= slack > 0.0
        solves = 0
        while True:
            solves += 1
            if solves > EXPLICIT_ROUNDS:
                return None, 0.0, "QP_rounds_exceeded", solves
            idx = np.nonzero(ws["in"])[0] if Ar is not None else np.zeros(0, dtype=int)
            nr = idx.size
            if nr:
                st = step[idx]
                has = ws["slk"][st]
                steps, col = np.unique(st[has], return_inverse=True)
            else:
                steps = np.zeros(0, dtype=int)
            ns = steps.size
            nz = nf + ns
            Ad, dlo, dhi, di = _rate_rows(rate, nz, ws)
            nd = di.size
            if nr:
                H = np.zeros((nz, nz))
                H[:nf, :nf] = Hd
                H[np.arange(nf, nz), np.arange(nf, nz)] = 2.0 * p.side_slack_weight
                g = np.concatenate([gd, np.full(ns, p.side_slack_l1)])
                A = np.zeros((nr, nz))
                A[:, :nf] = Ar[idx]
                A[np.nonzero(has)[0], nf + col] = 1.0
                A = np.vstack([Ad, A])
                bl = np.concatenate([lo, np.zeros(ns), dlo, rhs[idx]])
                bu = np.concatenate([hi, np.full(ns, QP_INF), dhi, np.full(nr, QP_INF)])
                sense = np.concatenate([ws["u"], ws["s"][steps], ws["d"][di], ws["r"][idx]])
            else:
                H, g, A = Hd, gd, Ad
                bl, bu = np.concatenate([lo, dlo]), np.concatenate([hi, dhi])
                sense = np.concatenate([ws["u"], ws["d"][di]])
            z, _, flag, info = daqp.solve(H, g, A, bu, bl, sense, iter_limit=s.qp_iter_limit)
            if flag == DAQP_INFEASIBLE and nr and not ws["slk"][step[idx]].all():
                ws["slk"][step[idx]] = True  # the hard rows conflict: every step in the QP gets its slack
                continue
            if flag not in DAQP_OK or not np.all(np.isfinite(z)):
                return None, 0.0, f"QP_failed_daqp_{flag}", solves
            lam = np.asarray(info["lam"])
            flags = self._sense(lam)
            ws["u"] = flags[:nf]
            ws["s"][:] = 0
            ws["s"][steps] = flags[nf:nz]
            _keep_rate_flags(ws, di, flags[nz:nz + nd])
            flags = np.concatenate([flags[:nz], flags[nz + nd:]])  # bounds, then the side rows
            lam = np.concatenate([lam[:nz], lam[nz + nd:]])
            dz, sl = z[:nf], z[nf:]
            ws["pos"] = np.zeros(N, dtype=bool)
            ws["pos"][steps[sl > 0.0]] = True
            if self._rates_violated(rate, ws, dz):
                continue
            if Ar is None:
                break
            ws["r"][:] = 0
            ws["r"][idx] = flags[nz:]
            lam_r = np.zeros(rhs.size)
            lam_r[idx] = lam[nz:]
            ws["lam_r"] = lam_r
            again = False
            # hard rows whose multipliers exceed the L1 weight: a slack there pays
            hard = idx[~has]
            if hard.size:
                need = _overloaded_steps(step[hard], lam_r[hard], p.side_slack_l1, N)
                if need.any():
                    ws["slk"] |= need
                    again = True
            s_step = np.zeros(N)
            s_step[steps] = sl
            viol = self._violated_omitted(ws, Ar, rhs, step, dz, s_step)
            if viol.any():
                ws["in"] |= viol
                again = True
            if not again:
                break
        # The model's decrease against the exact objective at the current iterate. A step without
        # a slack variable has zero slack now (else it would have one) and zero slack in the QP.
        sl_now = slack[steps]
        predicted = -(gd @ dz + 0.5 * dz @ (Hd @ dz)) + \
            p.side_slack_weight * (sl_now @ sl_now - sl @ sl) + p.side_slack_l1 * (sl_now.sum() - sl.sum())
        return dz, float(predicted), "", solves

    def _n_rate_rows(self, nfix: int) -> int:
        """Rate rows between free controls: within the first turn_accel_steps of them (the first
        free control's limit against the last fixed one is a bound)."""
        if self._du is None:
            return 0
        return max(min(self.N - nfix, self.p.turn_accel_steps) - 1, 0)

    def _screen_rates(self, rate, ws) -> None:
        """Rate rows in the QP: those within rate_screen_deg of their limit at the current iterate,
        and those active in the warm working set."""
        if rate is not None:
            _, dlo, dhi = rate
            scr = self.s.rate_screen_deg
            ws["din"] = (dlo >= -scr) | (dhi <= scr) | (ws["d"] != 0)

    def _sense(self, lam: np.ndarray) -> np.ndarray:
        return sqp_kernels.sense_flags(lam) if self.s.compiled else _sense(lam)

    def _rates_violated(self, rate, ws, dz) -> bool:
        """If the QP's solution violates a rate row left out of it, every rate row joins (one
        more solve, not one per row as they come: they chain along the horizon); True then."""
        if rate is None:
            return False
        D, dlo, dhi = rate
        if self.s.compiled:
            if not sqp_kernels.rate_rows_violated(D, dlo, dhi, ws["din"], dz, self.s.rate_tol_deg):
                return False
            ws["din"][:] = True
            return True
        out = ~ws["din"]
        if not out.any():
            return False
        step = D[out] @ dz[:D.shape[1]]
        tol = self.s.rate_tol_deg
        bad = (step < dlo[out] - tol) | (step > dhi[out] + tol)
        if not bad.any():
            return False
        ws["din"][:] = True
        return True

    def _violated_omitted(self, ws, Ar, rhs, step, dz, slack_by_step):
        """Rows left out of the QP that its solution violates, against their step's slack."""
        return ~ws["in"] & (Ar @ dz + slack_by_step[step] < rhs - self.s.row_tol_km)

    def _structure(self, nfix: int, full: bool = False):
        """What the QP's derivatives share for a given number of fixed controls (cached): the move
        blocks and, per block b and step k, how many of its controls act on the position at k."""
        key = (nfix, full)
        st = self._structures.get(key)
        if st is None:
            N, sl = self.N, slice(nfix, self.N)
            starts, lens = self._blocks(N - nfix, full)
            ends = starts + lens
            k = np.arange(N + 1)[:, None]
            # the position at step k depends on the free controls j <= k - 2 - nfix (a heading acts
            # one step later): J is how far into each block that reaches, cnt how many it counts
            J = np.clip(k - 1 - nfix, starts[None, :], ends[None, :])
            M = np.arange(N)[:, None]  # the second-order term: controls l <= M (absolute index)
            Ez = (np.clip(M - nfix + 1, starts[None, :], ends[None, :]) - starts[None, :]).astype(float)
            # the control-difference term: quadratic in u, a constant Hessian (the heading residuals'
            # is constant too, but moves with the weights: _heading_hessian)
            Hr = (2.0 * self._r * DEG * DEG) * self._DtD[sl, sl]
            D = np.diff(np.eye(N - nfix), axis=0)[:self._n_rate_rows(nfix)]  # rate rows: du_i - du_{i-1}
            st = {"starts": starts, "lens": lens, "J": J, "cnt": (J - starts[None, :]).astype(float),
                  "Ez": Ez, "Hr": _block_sum(Hr, starts), "DtD": np.ascontiguousarray(self._DtD[sl]),
                  "D": np.add.reduceat(D, starts, axis=1) if D.size else D[:, :starts.size]}
            self._structures[key] = st
        return st

    def _heading_hessian(self, nfix: int, st) -> np.ndarray:
        """The blocked Hessian of the heading residuals, 2 E'T'W_h T E (T: d sigma_k / d u_l = dt for
        l < k), in closed form: (T'W_h T)[l, m] = dt^2 S[max(l, m) + 1], S the suffix sums of the heading
        weights, so a block b1 before b2 gives len_b1 x (the sum of S over b2's controls) and a block
        with itself sum_i (2 (i - start) + 1) S[i + 1]: O(N + blocks^2). Kept while the weights and
        blocks stay (the cost "afd" moves them only when the route's end is inside the horizon)."""
        key = (nfix, st["starts"].size, self._wh.tobytes())
        if self._hh_key == key:
            return self._hh
        starts, lens = st["starts"], st["lens"]
        S = np.cumsum(self._wh[::-1])[::-1]  # S[j] = sum_{k >= j} wh_k
        g = S[nfix + 1:self.N + 1]  # per free control i (absolute l = nfix + i): S[l + 1]
        i = np.arange(g.size)
        col = np.add.reduceat(g, starts)
        diag = np.add.reduceat((2.0 * (i - np.repeat(starts, lens)) + 1.0) * g, starts)
        H = np.triu(np.outer(lens.astype(float), col), 1)
        H = H + H.T
        H[np.diag_indices_from(H)] = diag
        self._hh = (2.0 * (self.p.dt * DEG) ** 2) * H
        self._hh_key = key
        return self._hh

    def _qp(self, u, nfix, model, c_ref, s_ref, rows, lam_rows, full: bool = False):
        """One SQP iteration's QP in the blocked step dz (deg/s; du = E dz over the free controls):
        Hessian, gradient, bounds, and every side row linearised, in km: ``Ar dz + S_step >= rhs``."""
        N, dt, v = self.N, self.p.dt, self.speed
        st = self._structure(nfix, full)
        if self.s.compiled:
            return self._qp_compiled(u, nfix, model, c_ref, s_ref, rows, lam_rows, st)
        starts, J, cnt = st["starts"], st["J"], st["cnt"]
        sig, x, y, a, b, es = model
        sn, cs = np.sin(sig), np.cos(sig)
        CS, CC = np.cumsum(sn), np.cumsum(cs)
        CSk = np.concatenate(([0.0], CS[:-1]))  # CS[k-1]
        CCk = np.concatenate(([0.0], CC[:-1]))
        # d x_k / d u_l = -al (CS[k-1] - CS[l]), d y_k / d u_l = al (CC[k-1] - CC[l]) for k >= l + 2,
        # al = v dt^2 per rad/s (here per deg/s); rotated into the reference's along/cross axes:
        #   along:  al [(s CC[k-1] - c CS[k-1]) - (s_k CC[l] - c_k CS[l])]
        #   cross:  al [(c CC[k-1] + s CS[k-1]) - (c_k CC[l] + s_k CS[l])]
        # Summed over a block's controls l <= k - 2: the first term times their count, the second
        # through the partial sums SP0, SP1 of CC[l], CS[l] within the block (O(N x blocks), no mask).
        al = v * dt * dt * DEG
        C0 = np.concatenate(([0.0], np.cumsum(CC[nfix:N])))
        C1 = np.concatenate(([0.0], np.cumsum(CS[nfix:N])))
        SP0 = C0[J] - C0[starts]
        SP1 = C1[J] - C1[starts]
        sw, swb = np.sqrt(self._wa), np.sqrt(self._wb)
        ca = al * sw
        cb = al * swb
        Ra = (ca * (s_ref * CCk - c_ref * CSk))[:, None] * cnt - (ca * s_ref)[:, None] * SP0 + (ca * c_ref)[:, None] * SP1
        Rb = (cb * (c_ref * CCk + s_ref * CSk))[:, None] * cnt - (cb * c_ref)[:, None] * SP0 - (cb * s_ref)[:, None] * SP1
        Hd = Ra.T @ Ra
        Hd += Rb.T @ Rb
        Hd *= 2.0
        Hd += st["Hr"]
        Hd += self._heading_hessian(nfix, st)
        # gradient: position residuals through R; heading residuals through T (suffix sums); the
        # control differences through DtD
        wes = _suffix(self._wh * es)  # sum_{k >= m} wh_k es_k
        g_free = (2.0 * dt * DEG) * wes[nfix + 1:N + 1] + (2.0 * self._r * DEG) * (st["DtD"] @ u)
        gd = 2.0 * (Ra.T @ (sw * a) + Rb.T @ (swb * b)) + np.add.reduceat(g_free, starts)
        if self.s.exact_hessian:
            # second-order term of the positions: sum_k dL/dx_k d2x_k/du_l du_m (+ y), with
            # d2x_k/du_l du_m = -v dt^3 sum_{i=max(l,m)+1}^{k-1} cos(sigma_i) (sin for y);
            # dL/dp_k holds the objective's gradient and the side rows' multipliers
            gx = 2.0 * (self._wa * a * c_ref - self._wb * b * s_ref)
            gy = 2.0 * (self._wa * a * s_ref + self._wb * b * c_ref)
            if self.s.multiplier_curvature and lam_rows is not None and rows is not None \
                    and lam_rows.size == rows[0].size:
                np.add.at(gx, rows[0], lam_rows * rows[1] / KM)
                np.add.at(gy, rows[0], lam_rows * rows[2] / KM)
            # G(M) = sum_{k >= M+2} gx_k (CC[k-1] - CC[M]) + gy_k (CS[k-1] - CS[M]), M = 0..N-1
            Sp, Sx, Sy = _suffix(gx * CCk + gy * CSk), _suffix(gx), _suffix(gy)
            G = Sp[2:N + 2] - CC[:N] * Sx[2:N + 2] - CS[:N] * Sy[2:N + 2]
            # G(max(l, m)) = sum_{M >= max(l, m)} c_M [l <= M][m <= M], c_M = G(M) - G(M+1): a sum
            # of rank-one PSD matrices with weights c_M. The terms with negative weight (where the
            # objective is locally concave) are dropped: the Hessian stays positive definite and
            # is exact wherever the curvature is convex (ours; no eigen-decomposition needed).
            # Blocked: the indicator [l <= M] becomes Ez[M, b], the count of b's controls l <= M.
            c = (-v * dt ** 3 * DEG * DEG) * (G - np.append(G[1:], 0.0))
            Ez = st["Ez"]
            Hd += Ez.T @ (np.maximum(c, 0.0)[:, None] * Ez)
        lo = np.maximum.reduceat((-self._umax - u[nfix:]) / DEG, starts)
        hi = np.minimum.reduceat((self._umax - u[nfix:]) / DEG, starts)
        rate = self._rate_terms(u, nfix, st, lo, hi)
        if rows is None:
            return Hd, gd, lo, hi, None, None, None, rate
        kk, nx, ny, qx, qy, h, _ = rows
        # n . d p_k / d u_l = al [(ny CC[k-1] - nx CS[k-1]) - (ny CC[l] - nx CS[l])] for k >= l + 2
        Ar = (ny * CCk[kk] - nx * CSk[kk])[:, None] * cnt[kk] - ny[:, None] * SP0[kk] + nx[:, None] * SP1[kk]
        Ar *= al / KM
        rhs = (h - (nx * (x[kk] - qx) + ny * (y[kk] - qy))) / KM
        return Hd, gd, lo, hi, Ar, rhs, kk - 1, rate


    def _qp_compiled(self, u, nfix, model, c_ref, s_ref, rows, lam_rows, st):
        """``_qp`` by the compiled loops: the same QP (tests/test_sqp.py)."""
        p = self.p
        sig, x, y, a, b, es = model
        kk, nx, ny, qx, qy, h = _NO_ROWS if rows is None else rows[:6]
        if self.s.exact_hessian and self.s.multiplier_curvature and lam_rows is not None \
                and rows is not None and lam_rows.size == kk.size:
            lam_k, lam_x, lam_y, lam = kk, nx, ny, lam_rows
        else:
            lam_k, lam_x, lam_y, lam = _NO_ROWS[0], _NO_ROWS[1], _NO_ROWS[2], _NO_ROWS[1]
        Hd, gd, lo, hi, Ar, rhs = sqp_kernels.qp_terms(
            sig, a, b, es, u, nfix, c_ref, s_ref, self._wa, self._wb, self._wh, self._r, self.speed, p.dt, DEG,
            st["starts"], st["lens"], self.s.exact_hessian, lam_k, lam_x, lam_y, lam,
            kk, nx, ny, qx, qy, h, x, y, self._umax)
        Hd += st["Hr"]
        Hd += self._heading_hessian(nfix, st)
        rate = self._rate_terms(u, nfix, st, lo, hi)
        if rows is None:
            return Hd, gd, lo, hi, None, None, None, rate
        return Hd, gd, lo, hi, Ar, rhs, kk - 1, rate

    def _rate_terms(self, u, nfix, st, lo, hi):
        """The rate rows (matrix, lower, upper bounds, deg/s) of the blocked step, or None; the first
        free control's limit against the last fixed one tightens the bounds ``lo``, ``hi`` in place."""
        if self._du is None:
            return None
        du = self._du
        if nfix:  # the first free control against the last one on its way: a bound
            lo[0] = max(lo[0], (u[nfix - 1] - du - u[nfix]) / DEG)
            hi[0] = min(hi[0], (u[nfix - 1] + du - u[nfix]) / DEG)
        step_u = (u[nfix + 1:] - u[nfix:-1])[:st["D"].shape[0]]
        return st["D"], (-du - step_u) / DEG, (du - step_u) / DEG


_kernels_ready = False


def warm_up_kernels() -> float:
    """Compile (or load from Numba's cache) the fast path's loops before the first real step, so
    that no step's solve time holds it: two solves of a small crossing, with and without side rows,
    through the same calls as every step. Once per process; returns the seconds it took."""
    global _kernels_ready
    if _kernels_ready:
        return 0.0
    t0 = time.perf_counter()
    _kernels_ready = True  # before the solves, which construct solvers themselves
    p = MpcParams(horizon=30, disk_constraints=False, max_turn_accel=math.radians(SIDED_TURN_ACCEL_DEG))
    solver = SqpSolver(p, 60.0)
    k = np.arange(31.0)
    ref = np.stack([60.0 * k, np.zeros(31), np.zeros(31)], axis=1)
    q = np.stack([60.0 * k + 500.0, np.full(31, 100.0)], axis=1)[None]
    offsets = np.full((1, 31), np.nan)
    offsets[0, 5:] = p.rho
    for off in (np.full((1, 31), np.nan), offsets):
        sol = solver.solve(np.zeros(3), ref, q, np.array([[0.0, -1.0]]), off, fixed_u=np.zeros(1))
        if not np.all(np.isfinite(sol.u)):
            raise RuntimeError(f"the SQP's compiled loops gave a non-finite plan on the warm-up problem ({sol.status})")
    return time.perf_counter() - t0


# the side rows' arrays when there are none (the compiled loops take arrays, not None)
_NO_ROWS = (np.zeros(0, dtype=np.intp), np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0))


def _block_sum(H: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """E^T H E for the 0/1 block matrix E whose blocks start at ``starts``."""
    return np.add.reduceat(np.add.reduceat(H, starts, axis=0), starts, axis=1)


def _rate_rows(rate, ncols: int, ws):
    """The rate rows in the QP (``ws["din"]``) for ``ncols`` variables (the controls first):
    matrix, lower, upper bounds and their indices among all rate rows."""
    if rate is None:
        return np.zeros((0, ncols)), np.zeros(0), np.zeros(0), np.zeros(0, dtype=int)
    D, dlo, dhi = rate
    di = np.nonzero(ws["din"])[0]
    Dd = D[di]
    if Dd.shape[1] != ncols:
        Dd = np.hstack([Dd, np.zeros((Dd.shape[0], ncols - Dd.shape[1]))])
    return Dd, dlo[di], dhi[di], di


def _keep_rate_flags(ws, di: np.ndarray, flags: np.ndarray) -> None:
    """DAQP's working-set flags of the rate rows in the QP; rows left out are inactive."""
    ws["d"][:] = 0
    ws["d"][di] = flags


def _pick_primaries(idx: np.ndarray, st: np.ndarray, soft: np.ndarray, primary: np.ndarray,
                    value: np.ndarray) -> None:
    """For each soft step without a primary row, the included row (``idx``, at steps ``st``) of
    largest ``value`` becomes its primary (the first such row on ties), in place."""
    need = soft[st] & (primary[st] < 0)
    if not need.any():
        return
    cand, cst = idx[need], st[need]
    order = np.lexsort((-value[cand], cst))  # by step, then value descending (stable: first on ties)
    cst_o = cst[order]
    first = np.ones(cst_o.size, dtype=bool)
    first[1:] = cst_o[1:] != cst_o[:-1]
    primary[cst_o[first]] = cand[order][first]


def _overloaded_steps(steps: np.ndarray, lam: np.ndarray, w1: float, n: int) -> np.ndarray:
    """Steps (bool, by step) whose hard rows carry more multiplier than the slack's L1 weight w1:
    below it a zero slack is optimal; above it the step needs its slack."""
    per_step = np.zeros(n)
    np.add.at(per_step, steps, np.abs(lam))
    return per_step > w1 * (1.0 + 1e-9)


def _suffix(z: np.ndarray) -> np.ndarray:
    """Suffix sums with a trailing zero: out[m] = sum_{k >= m} z_k."""
    return np.concatenate((np.cumsum(z[::-1])[::-1], [0.0]))


def _sense(lam: np.ndarray) -> np.ndarray:
    """DAQP working-set flags from its multipliers: active (1), at the lower bound (+2) when lam < 0."""
    return np.where(lam != 0.0, np.where(lam < 0.0, 3, 1), 0).astype(np.int32)
