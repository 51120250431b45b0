"""The paper's MPC, eq. (2), as a CasADi/IPOPT nonlinear program.

One NLP is built per parameter set and reused every step (parameters carry the state, the
references and the intruder predictions). Inside the NLP positions are in km and turn rates in
deg/s, and the whole objective is divided by ``OBJ_SCALE``: IPOPT converges far better on O(1)
numbers, and neither scaling moves the optimum of eq. (2).

Two optional additions serve the passing-side logic (``agent.passing_side``):
- side constraints: ``n_j . (p_k - q_jk) >= h_jk - e_k`` (a half-plane on one side of intruder
  j's predicted position; ``h_jk`` very negative switches the row off);
- fixed leading controls (bounds ``lb = ub``): the commands already on their way (pi_predict).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from bus_schemas.vocabulary import MAX_TURN_RATE_RAD, PAPER_HORIZON

NM = 1852.0
KM = 1000.0
DEG = math.pi / 180.0
OBJ_SCALE = 1e6  # objective divisor (m^2 -> km^2): leaves the optimum unchanged
ACCEPTABLE = ("Solve_Succeeded", "Solved_To_Acceptable_Level")  # IPOPT statuses with a usable plan
SIDE_OFF_KM = -1e3  # h_jk for an inactive side-constraint row (a half-plane 1000 km away)
# The cost "afd" (afd_weights): the distance over which an offset left at the plan's end is rejoined
REJOIN_MIN_M = 1000.0  # m: the least (ours: about 15 s of flight at 120 kt; a route's end is near)
REJOIN_DEFAULT_M = 20_000.0  # m: when the caller gives none (ours: the paper encounters' 10 NM beyond the CPA)


@dataclass(frozen=True)
class MpcParams:
    """Weights and limits of eq. (2). Defaults are the paper's Section IV values."""

    horizon: int = PAPER_HORIZON  # N: 2 min look-ahead at t_e = 1 s (paper §IV)
    dt: float = 1.0  # t_e (paper §II-A)
    rho: float = 1.8 * NM  # soft separation radius (paper §IV), 3333.6 m
    q: float = 500.0  # Q = 500 I on (x, y, sigma) (paper §IV)
    q_f: float = 500.0  # Q_f = 500 I (paper §IV)
    cross_ratio: float = 1.0  # cross-track share of Q on position; 1 = eq. (2)'s isotropic Q (ours)
    # What the plan minimises (ours): "track", eq. (2)'s position error against the reference at every
    # step (q, q_f, cross_ratio); "afd", the additional flight distance itself (afd_weights):
    # the lag each step's heading error adds, v dt (1 - cos e) ~ v dt e^2 / 2, plus the lag of rejoining
    # the route from the plan's end, a cross-track offset d rejoined over a distance L costing d^2 / (2 L)
    cost: str = "track"
    afd_scale: float = 1.0  # "afd": units of the scaled objective per metre of additional flight distance
    r: float = 1000.0  # R on successive control differences (paper §IV)
    max_turn_rate: float = MAX_TURN_RATE_RAD  # |u| <= 2 deg/s (paper §IV)
    # |u_k - u_{k-1}| <= max_turn_accel * dt for the first turn_accel_steps free controls, the first
    # one against the last command already on its way (rad/s per s). None: eq. (2) as printed, no
    # limit. The sided variant sets bus_schemas.logic_settings.SIDED_TURN_ACCEL_DEG.
    max_turn_accel: float | None = None
    # The limit binds the first this many free controls (ours): the one issued next and the near
    # part of the plan. Over the whole horizon, up to 119 rows active at once made the QP's slowest
    # solves 2-3x slower (circle6: 150 ms against 50 ms), for a far plan re-made every second.
    turn_accel_steps: int = 10
    slack_weight: float = 1.0  # weight of eps_k^2 (eq. (2) prints weight 1)
    side_slack_weight: float = 1e3  # per km^2 of side-constraint slack (ours, not the paper's)
    side_slack_l1: float = 1e4  # per km of side-constraint slack: an exact penalty, well conditioned (ours)
    max_intruders: int = 4  # intruder slots in the NLP; unused slots are parked far away
    disk_constraints: bool = True  # eq. (2c); the sided variant replaces them by half-planes
    ipopt_max_iter: int = 300
    ipopt_tol: float = 1e-6


@dataclass
class MpcSolution:
    u: np.ndarray  # (N,) rad/s
    states: np.ndarray  # (N+1, 3) m, m, rad
    slack_m2: np.ndarray  # (N,) disk slack eps_k in m^2
    side_slack_m: np.ndarray  # (N,) side-constraint slack in m
    cost: float
    success: bool
    status: str
    iterations: int
    solve_time_s: float


class MpcSolver:
    """Builds eq. (2) once, then solves it for given parameters with warm starts."""

    def __init__(self, params: MpcParams, speed: float):
        self.p = params
        self.speed = float(speed)
        self._build()
        self._warm: dict | None = None
        self._weights = default_weights(params, self.speed)

    # -- construction -------------------------------------------------------------------------
    def _build(self) -> None:
        p, N, M = self.p, self.p.horizon, self.p.max_intruders
        v_km = self.speed * p.dt / KM
        rho_km = p.rho / KM
        X = ca.SX.sym("X", 3, N + 1)  # x_km, y_km, sigma_rad
        U = ca.SX.sym("U", N)  # deg/s
        E = ca.SX.sym("E", N)  # disk slack, in units of rho^2
        S = ca.SX.sym("S", N)  # side slack, km
        x0 = ca.SX.sym("x0", 3)
        ref = ca.SX.sym("ref", 3, N + 1)  # reference s_bar_k (km, km, rad); column N = target
        q = ca.SX.sym("q", 2 * M, N + 1)  # intruder predicted positions (km)
        nrm = ca.SX.sym("n", 2 * M)  # side normals
        h = ca.SX.sym("h", M, N + 1)  # side offsets (km); SIDE_OFF_KM = inactive
        u_prev = ca.SX.sym("u_prev")  # command before u_0 (deg/s), for the smoothness term at k=0

        s_u = (DEG * DEG) / OBJ_SCALE  # (deg/s)^2 -> (rad/s)^2
        s_eps = (p.rho ** 4) / OBJ_SCALE  # eps in rho^2 units -> m^2, squared

        # The weights of the along-track, cross-track and heading residuals per step, already
        # divided by OBJ_SCALE (default_weights: eq. (2)'s Q, Q_f, or the cost "afd")
        Wt = ca.SX.sym("W", 3, N + 1)

        def residual_cost(k):
            # Position error split along and across the reference track: along-track error (lag)
            # cannot be recovered at constant speed, so it is what additional flight distance costs.
            dx = X[0, k] - ref[0, k]
            dy = X[1, k] - ref[1, k]
            c, s = ca.cos(ref[2, k]), ca.sin(ref[2, k])
            return (KM * KM * (Wt[0, k] * (c * dx + s * dy) ** 2 + Wt[1, k] * (c * dy - s * dx) ** 2)
                    + Wt[2, k] * (X[2, k] - ref[2, k]) ** 2)

        J = 0
        for k in range(N):
            J += residual_cost(k)
            if k >= 1:
                J += p.r * s_u * (U[k] - U[k - 1]) ** 2
            J += p.slack_weight * s_eps * E[k] ** 2
            J += p.side_slack_weight * S[k] ** 2 + p.side_slack_l1 * S[k]
        J += residual_cost(N)

        g, lbg, ubg = [], [], []
        g.append(X[:, 0] - x0)
        lbg += [0.0] * 3
        ubg += [0.0] * 3
        for k in range(N):
            nxt = X[:, k] + ca.vertcat(v_km * ca.cos(X[2, k]), v_km * ca.sin(X[2, k]), U[k] * DEG * p.dt)
            g.append(X[:, k + 1] - nxt)
            lbg += [0.0] * 3
            ubg += [0.0] * 3
        # eq. (2c) for k = 1..N (the k = 0 position is the measured state: no decision there)
        for j in range(M if p.disk_constraints else 0):
            for k in range(1, N + 1):
                dxj = X[0, k] - q[2 * j, k]
                dyj = X[1, k] - q[2 * j + 1, k]
                g.append(dxj * dxj + dyj * dyj - rho_km * rho_km * (1.0 - E[k - 1]))
                lbg.append(0.0)
                ubg.append(ca.inf)
        for j in range(M):
            for k in range(1, N + 1):
                side = nrm[2 * j] * (X[0, k] - q[2 * j, k]) + nrm[2 * j + 1] * (X[1, k] - q[2 * j + 1, k])
                g.append(side - h[j, k] + S[k - 1])
                lbg.append(0.0)
                ubg.append(ca.inf)

        self._rate_rows = len(lbg)  # first of the rate rows, if any: u_k - u_{k-1}, k = 1..N-1
        if p.max_turn_accel is not None:  # bounds per solve: only the free controls are limited
            for k in range(1, N):
                g.append(U[k] - U[k - 1])
                lbg.append(-ca.inf)
                ubg.append(ca.inf)
        w = ca.vertcat(ca.reshape(X, -1, 1), U, E, S)
        par = ca.vertcat(x0, ca.reshape(ref, -1, 1), ca.reshape(q, -1, 1), nrm, ca.reshape(h, -1, 1), u_prev,
                         ca.reshape(Wt, -1, 1))
        # J does not use u_prev directly in eq. (2) (sum starts at k=1); kept as a parameter so
        # the layout can carry it without a rebuild.
        J += 0 * u_prev
        nlp = {"x": w, "p": par, "f": J, "g": ca.vertcat(*g)}
        opts = {
            "ipopt.print_level": 0,
            "print_time": False,
            "ipopt.sb": "yes",
            "ipopt.max_iter": p.ipopt_max_iter,
            "ipopt.tol": p.ipopt_tol,
            "ipopt.acceptable_tol": 1e-4,
            "ipopt.acceptable_iter": 5,
            "ipopt.warm_start_init_point": "yes",
            "ipopt.warm_start_bound_push": 1e-6,
            "ipopt.warm_start_mult_bound_push": 1e-6,
            "ipopt.mu_init": 1e-3,
            "ipopt.linear_solver": "mumps",
        }
        self._solver = ca.nlpsol("mpc", "ipopt", nlp, opts)
        self._lbg = np.array(lbg, dtype=float)
        self._ubg = np.array(ubg, dtype=float)
        self._nx = 3 * (N + 1)
        self._nw = self._nx + 3 * N
        umax = p.max_turn_rate / DEG
        self._lbw = np.concatenate([np.full(self._nx, -np.inf), np.full(N, -umax), np.zeros(N), np.zeros(N)])
        self._ubw = np.concatenate([np.full(self._nx, np.inf), np.full(N, umax), np.full(N, np.inf), np.full(N, np.inf)])

    # -- solving ------------------------------------------------------------------------------
    def reset(self) -> None:
        self._warm = None

    def save_warm(self) -> dict | None:
        return self._warm

    def restore_warm(self, warm: dict | None) -> None:
        self._warm = warm

    def solve(
        self,
        x0: np.ndarray,
        ref: np.ndarray,
        intruders: np.ndarray,
        normals: np.ndarray | None = None,
        offsets: np.ndarray | None = None,
        fixed_u: np.ndarray | None = None,
        init_u: np.ndarray | None = None,
        weights=None,
    ) -> MpcSolution:
        """Solve eq. (2) from state ``x0`` (m, m, rad).

        ref: (N+1, 3) reference; row N is the terminal target. intruders: (m, N+1, 2) predicted
        positions (m), m <= max_intruders. normals: (m, 2) unit side normals; offsets: (m, N+1)
        side offsets in m (NaN = inactive). fixed_u: leading controls (rad/s) held fixed.
        init_u: initial guess for the controls when there is no warm start (rad/s).
        """
        p, N, M = self.p, self.p.horizon, self.p.max_intruders
        m = 0 if intruders is None else len(intruders)
        if m > M:
            raise ValueError(f"{m} intruders exceed the NLP's {M} slots (MpcParams.max_intruders)")
        q = np.zeros((2 * M, N + 1))
        # Unused slots are parked 10^4 km away from the own position: their rows never bind.
        q[0::2, :] = x0[0] / KM + 1e4
        q[1::2, :] = x0[1] / KM + 1e4
        nrm = np.zeros(2 * M)
        nrm[0::2] = 1.0
        h = np.full((M, N + 1), SIDE_OFF_KM)
        for j in range(m):
            q[2 * j] = intruders[j][:, 0] / KM
            q[2 * j + 1] = intruders[j][:, 1] / KM
            if normals is not None and offsets is not None:
                nrm[2 * j : 2 * j + 2] = normals[j]
                hj = np.asarray(offsets[j], dtype=float) / KM
                h[j] = np.where(np.isfinite(hj), hj, SIDE_OFF_KM)
        refk = np.array(ref, dtype=float).copy()
        refk[:, :2] /= KM
        x0k = np.array([x0[0] / KM, x0[1] / KM, x0[2]])
        if weights is None:
            weights = self._weights
        W = np.stack([np.asarray(w, dtype=float) for w in weights])
        if W.shape != (3, N + 1):
            raise ValueError(f"weights need 3 x {N + 1} values, got {W.shape}")
        par = np.concatenate([x0k, refk.T.reshape(-1, order="F"), q.reshape(-1, order="F"), nrm,
                              h.reshape(-1, order="F"), [0.0], W.reshape(-1, order="F")])

        lbw, ubw = self._lbw.copy(), self._ubw.copy()
        nfix = 0
        if fixed_u is not None and len(fixed_u):
            nfix = min(len(fixed_u), N)
            fu = np.clip(np.asarray(fixed_u[:nfix]) / DEG, -p.max_turn_rate / DEG, p.max_turn_rate / DEG)
            lbw[self._nx : self._nx + nfix] = fu
            ubw[self._nx : self._nx + nfix] = fu

        lbg, ubg = self._lbg, self._ubg
        if p.max_turn_accel is not None:  # rows k = max(nfix, 1)..nfix + steps - 1 (row k-1 of the block)
            du = p.max_turn_accel * p.dt / DEG
            lbg, ubg = lbg.copy(), ubg.copy()
            first = self._rate_rows + max(nfix, 1) - 1
            last = self._rate_rows + min(nfix + p.turn_accel_steps - 1, N - 1)
            lbg[first:last] = -du
            ubg[first:last] = du
        w0, lam_x0, lam_g0 = self._initial_guess(x0k, init_u, lbw, ubw)
        args = dict(x0=w0, p=par, lbx=lbw, ubx=ubw, lbg=lbg, ubg=ubg)
        if lam_x0 is not None:
            args.update(lam_x0=lam_x0, lam_g0=lam_g0)
        t0 = time.perf_counter()
        sol = self._solver(**args)
        dt_solve = time.perf_counter() - t0
        stats = self._solver.stats()
        w = np.array(sol["x"]).ravel()
        self._warm = {"w": w, "lam_x": np.array(sol["lam_x"]).ravel(), "lam_g": np.array(sol["lam_g"]).ravel()}
        X = w[: self._nx].reshape(N + 1, 3).copy()
        X[:, :2] *= KM
        U = w[self._nx : self._nx + N] * DEG
        E = w[self._nx + N : self._nx + 2 * N] * p.rho ** 2
        S = w[self._nx + 2 * N :] * KM
        return MpcSolution(
            u=U, states=X, slack_m2=E, side_slack_m=S, cost=float(sol["f"]) * OBJ_SCALE,
            success=bool(stats.get("success", False)) or stats.get("return_status") in ACCEPTABLE,
            status=str(stats.get("return_status", "")),
            iterations=int(stats.get("iter_count", -1)), solve_time_s=dt_solve,
        )

    def _initial_guess(self, x0k, init_u, lbw, ubw):
        """Warm start: the previous solution shifted by one step; else roll out ``init_u``."""
        p, N = self.p, self.p.horizon
        umax = p.max_turn_rate / DEG
        if self._warm is not None:
            w = self._warm["w"]
            U = np.append(w[self._nx + 1 : self._nx + N], w[self._nx + N - 1])
            E = np.append(w[self._nx + N + 1 : self._nx + 2 * N], 0.0)
            S = np.append(w[self._nx + 2 * N + 1 :], 0.0)
            lam_x, lam_g = self._warm["lam_x"], self._warm["lam_g"]
        else:
            U = np.zeros(N) if init_u is None else np.asarray(init_u, dtype=float)[:N] / DEG
            E = np.zeros(N)
            S = np.zeros(N)
            lam_x = lam_g = None
        U = np.clip(U, lbw[self._nx : self._nx + N], ubw[self._nx : self._nx + N])
        U = np.clip(U, -umax, umax)
        X = rollout(x0k * np.array([KM, KM, 1.0]), U * DEG, self.speed, p.dt)
        X[:, :2] /= KM
        w0 = np.concatenate([X.reshape(-1), U, E, S])
        return w0, lam_x, lam_g


def default_weights(p: MpcParams, speed: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The along-track, cross-track and heading weights per step (N+1, scaled as in agent.mpc) of
    the cost ``p.cost``: "track", eq. (2)'s Q on every step and Q_f on the last, the cross-track
    share ``cross_ratio``; "afd", ``afd_weights`` with the rejoin over ``REJOIN_DEFAULT_M``."""
    N = p.horizon
    if p.cost == "afd":
        return afd_weights(p, speed, N, REJOIN_DEFAULT_M)
    w = np.full(N + 1, p.q)
    w[N] = p.q_f  # (k = 0 is the measured state: a constant, kept so costs equal IPOPT's)
    w = w / OBJ_SCALE
    return w, p.cross_ratio * w, w


def afd_weights(p: MpcParams, speed: float, k_end: int, rejoin_m: float):
    """The cost "afd": the plan's additional flight distance, in ``p.afd_scale`` per metre.

    At constant speed a step flown at heading error e from the route's track gains v dt cos(e) along
    it instead of v dt: it adds v dt (1 - cos e) ~ v dt e^2 / 2 of lag, which is additional flight
    distance once the aircraft is back on its route (domain-notes, AFD). What is left at the plan's
    end step ``k_end`` (its last step, or the step at which the route ends) is a cross-track offset d;
    rejoining over a distance L at the constant angle d / L costs L (d / L)^2 / 2 = d^2 / (2 L) more.
    So the heading residuals of steps 1..k_end weigh v dt / 2 per rad^2 and the cross-track residual
    at k_end 1 / (2 L) per m^2; no along-track weight (the headings already count the lag) and
    nothing after k_end (past the route's end nothing is scored)."""
    N = p.horizon
    k_end = int(min(max(k_end, 1), N))
    wa = np.zeros(N + 1)
    wb = np.zeros(N + 1)
    wh = np.zeros(N + 1)
    wh[1:k_end + 1] = p.afd_scale * speed * p.dt / 2.0
    wb[k_end] = p.afd_scale / (2.0 * max(rejoin_m, REJOIN_MIN_M))
    return wa, wb, wh


def rollout(x0: np.ndarray, u: np.ndarray, speed: float, dt: float = 1.0) -> np.ndarray:
    """States (len(u)+1, 3) of the paper's unicycle from ``x0`` under turn rates ``u`` (rad/s).

    Vectorised: sigma_k is a cumulative sum; positions are cumulative sums of the Euler steps.
    """
    x0 = np.asarray(x0, dtype=float)
    u = np.asarray(u, dtype=float)
    sig = x0[2] + np.concatenate([[0.0], np.cumsum(u * dt)])
    step = speed * dt
    xs = x0[0] + np.concatenate([[0.0], np.cumsum(step * np.cos(sig[:-1]))])
    ys = x0[1] + np.concatenate([[0.0], np.cumsum(step * np.sin(sig[:-1]))])
    return np.stack([xs, ys, sig], axis=1)
