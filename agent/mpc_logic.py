"""The intent-aware MPC logic: estimator output in, one turn-rate command out, once a second.

Variants
- ``paper``: eq. (2) as printed. Own reference and every neighbour come from Dubins intent paths;
  the solver is warm-started from the previous solution. Shows the passing-side problem.
- ``sided`` (default): eq. (2) plus a passing side per intruder kept with hysteresis
  (``agent.passing_side``), neighbours predicted from their published plans (plan exchange),
  and the own plan started from the commands already on their way.

Delay policies (paper §III-B, with delta the nominal delay in whole steps)
- ``common``:  issue u_{0|t}; it acts at t+delta, so the aircraft flies u_{0|t-delta}.
- ``delay``:   issue u_{delta|t}; the aircraft flies u_{delta|t-delta} (the paper's proposal).
- ``predict``: the first delta controls are fixed to the queued commands (the reference starts
  from the state at which the new command will act); issue u_{delta|t}.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np

from agent import passing_side as ps
from agent.dead_time import DeadTimeEstimator
from agent.neighbours import clear_of_reference, near_neighbours
from agent.mpc import REJOIN_MIN_M, MpcParams, MpcSolver, afd_weights, rollout
from agent.prediction import intent_path, predict_track
from agent.sqp import SqpSettings, SqpSolver
from agent.route import RouteTracker
from agent.types import Decision, OwnState, Pose, Track
from bus_schemas.logic_settings import AUTOPILOT_RESPONSE_LAG_S, UNICYCLE_RESPONSE_LAG_S, MpcSettings
from bus_schemas.vocabulary import DELAY_ESTIMATES, MAX_HORIZON, MIN_HORIZON, PAPER_HORIZON, POLICIES, SOLVERS, VARIANTS
ON_REFERENCE_M = 1.0  # m: closer than this to the reference, with no threat, the reference is the plan
ON_REFERENCE_RAD = 1e-4  # rad: same, for the heading
SHARE = 0.5  # share of rho each of two equipped aircraft takes on (ours)
SKIP_MARGIN = 2_000.0  # m beyond rho: no neighbour this close to the reference -> reference is the plan


@dataclass(frozen=True)
class MpcLogicConfig:
    variant: str = "sided"
    policy: str = "predict"
    reference: str = "route"  # "route": the flight plan in time (ours); "intent": Dubins from now (paper)
    nominal_delay_s: float = 1.0
    # s of the autopilot's turn-rate lag, modelled by its equivalent dead time: added, in whole steps,
    # to the commands on their way (bus_schemas.logic_settings.AUTOPILOT_RESPONSE_LAG_S)
    response_lag_s: float = 0.0
    mpc: MpcParams = field(default_factory=MpcParams)
    solver: str = "sqp"
    sqp: SqpSettings = field(default_factory=SqpSettings)
    # length of the side rows' entry funnel, in rho, against an intruder without a plan and against
    # one that publishes its plan (agent.passing_side.FUNNEL, FUNNEL_EQUIPPED; logic parameters
    # funnel_rho, funnel_rho_equipped): longer starts the avoidance earlier and more gently
    funnel_rho: float = ps.FUNNEL
    funnel_rho_equipped: float = ps.FUNNEL_EQUIPPED
    # the side rows' shape along the relative track (agent.passing_side.side_rows): "band" or "disk"
    side_shape: str = "band"
    # what an equipped neighbour's share rows are measured against: "route", its predicted plan projected
    # on its route line (on_route_line); "intent", its intent path from its present pose
    share_reference: str = "route"
    # m the side rows ask beyond rho + SIDE_BUFFER: a margin for the errors of the sensed positions
    # (bus_schemas.logic_settings.SENSOR_MARGIN_M derives one from the AR(1) errors' statistics)
    separation_margin_m: float = 0.0
    # the delay planned with: "nominal" (nominal_delay_s + response_lag_s) or "observed", the dead time
    # the own flight shows (agent.dead_time), the nominal one until a command shows it
    delay_estimate: str = "nominal"
    # coordinated sides (_coordinated): an equipped pair flies one side, its leader's (the lower id) or
    # the one either aircraft chose; against several threats a side no plan can keep is switched
    coordination: bool = False
    # conflicts found on the own plan against the neighbours' predicted plans too (PassingSideMemory)
    plan_conflicts: bool = False

    def __post_init__(self):
        for name in ("funnel_rho", "funnel_rho_equipped"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{name} must be a positive number of rho, got {v!r}")
        if self.solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {self.solver!r}")
        if self.solver == "sqp" and self.variant != "sided":
            raise ValueError("solver 'sqp' solves the sided variant (half-plane rows); variant "
                             f"{self.variant!r} (the disk of eq. (2c)) needs solver 'ipopt'")
        if self.solver == "sqp" and self.mpc.disk_constraints:
            raise ValueError("solver 'sqp' has no disk constraint (eq. (2c)); use solver 'ipopt' with disk = true")
        if not (isinstance(self.mpc.horizon, int) and MIN_HORIZON <= self.mpc.horizon <= MAX_HORIZON):
            raise ValueError(f"horizon must be a whole number of steps in [{MIN_HORIZON}, {MAX_HORIZON}], "
                             f"got {self.mpc.horizon!r}")
        if self.variant not in VARIANTS:
            raise ValueError(f"variant must be one of {VARIANTS}, got {self.variant!r}")
        if self.policy not in POLICIES:
            raise ValueError(f"policy must be one of {POLICIES}, got {self.policy!r}")
        if not (self.nominal_delay_s >= 0.0 and math.isfinite(self.nominal_delay_s)):
            raise ValueError(f"nominal_delay_s must be finite and >= 0, got {self.nominal_delay_s}")
        if self.delay_estimate not in DELAY_ESTIMATES:
            raise ValueError(f"delay_estimate must be one of {DELAY_ESTIMATES}, got {self.delay_estimate!r}")
        if not (self.separation_margin_m >= 0.0 and math.isfinite(self.separation_margin_m)):
            raise ValueError(f"separation_margin_m must be finite and >= 0, got {self.separation_margin_m}")
        if not (self.response_lag_s >= 0.0 and math.isfinite(self.response_lag_s)):
            raise ValueError(f"response_lag_s must be finite and >= 0, got {self.response_lag_s}")


def logic_config(settings: MpcSettings, max_turn_rate: float, policy: str, nominal_delay_s: float,
                 on_autopilot: bool = False) -> MpcLogicConfig:
    """The MPC's configuration from its validated settings (every variant default resolved there)."""
    d = SqpSettings()
    pick = lambda v, default: default if v is None else v  # noqa: E731  (None: the fast path's default)
    sqp = replace(d, max_iter=pick(settings.sqp_max_iter, d.max_iter),
                  step_tol_deg=float(pick(settings.sqp_step_tol_deg, d.step_tol_deg)),
                  block_fine=pick(settings.sqp_block_fine, d.block_fine),
                  block_len=pick(settings.sqp_block_len, d.block_len),
                  block_far=pick(settings.sqp_block_far, d.block_far),
                  block_far_len=pick(settings.sqp_block_far_len, d.block_far_len),
                  compiled=pick(settings.sqp_compiled, d.compiled))
    accel = float(settings.turn_accel_deg)
    mpc = replace(MpcParams(), max_turn_rate=max_turn_rate, horizon=settings.horizon, r=float(settings.r),
                  q=float(settings.q), q_f=float(settings.q_f), cost=settings.cost,
                  disk_constraints=bool(settings.disk), cross_ratio=float(settings.cross_ratio),
                  max_turn_accel=math.radians(accel) if accel > 0.0 else None)
    lag = settings.response_lag_s
    if lag is None:
        lag = AUTOPILOT_RESPONSE_LAG_S if on_autopilot else UNICYCLE_RESPONSE_LAG_S
    return MpcLogicConfig(variant=settings.variant, policy=policy, nominal_delay_s=nominal_delay_s,
                          response_lag_s=float(lag), reference=settings.reference, mpc=mpc, solver=settings.solver,
                          funnel_rho=float(settings.funnel_rho), funnel_rho_equipped=float(settings.funnel_rho_equipped),
                          side_shape=settings.side_shape, separation_margin_m=float(settings.separation_margin_m),
                          share_reference=settings.share_reference, delay_estimate=settings.delay_estimate,
                          coordination=bool(settings.coordination), plan_conflicts=bool(settings.plan_conflicts),
                          sqp=sqp)


def build(setup, settings: MpcSettings) -> "MpcLogic":
    """The factory of the logic ``mpc`` (bus_schemas.logics): ``setup`` is an agent.logic.LogicSetup."""
    return MpcLogic(setup.ac_id, setup.speed, list(setup.route),
                    logic_config(settings, setup.max_turn_rate, setup.policy, setup.nominal_delay_s,
                                 setup.on_autopilot), setup.initial)


def flight_plan(initial: Pose, route: list[Pose], speed: float, max_turn_rate: float, dt: float = 1.0
                ) -> np.ndarray:
    """The planned 4-D trajectory (K, 3) from the initial pose through every waypoint by Dubins
    paths at constant speed, sampled every dt; straight past the last waypoint."""
    from agent.dubins import dubins_shortest, turn_radius

    r = turn_radius(speed, max_turn_rate)
    pieces, start = [], initial
    for wp in route:
        length = dubins_shortest((start.x, start.y, start.sigma), (wp.x, wp.y, wp.sigma), r).length
        n = max(1, int(math.ceil(length / (speed * dt))))
        seg, _ = intent_path(start, wp, speed, max_turn_rate, n, dt)
        pieces.append(seg[:-1])
        start = Pose(*seg[-1])
    pieces.append(np.array([start.as_array()]))
    return np.vstack(pieces)


def on_route_line(xy: np.ndarray, waypoint: Pose) -> np.ndarray:
    """Positions ``xy`` (K, 2) projected on the route line into ``waypoint`` (through it, along its
    heading): where a neighbour would be at the same progress had it not left its route. The share
    rows of an equipped pair are measured against it (``share_reference = "route"``): against the
    other's intent path from its present pose, a neighbour that had already turned away seemed to need
    less from the own aircraft, so one aircraft of a pair ended up doing nearly all of the avoidance
    once sensor errors broke the pair's symmetry (docs/mpc.md, "The cooperative split")."""
    w = np.array([math.cos(waypoint.sigma), math.sin(waypoint.sigma)])
    base = np.array([waypoint.x, waypoint.y])
    along = (xy[:, :2] - base) @ w
    return base + along[:, None] * w


def _allclose(a: np.ndarray, b: np.ndarray, atol: float, rtol: float = 1e-5) -> bool:
    """``np.allclose(a, b, rtol, atol)`` for finite arrays of one shape, at a tenth of its cost."""
    return bool(np.all(np.abs(a - b) <= atol + rtol * np.abs(b)))


def _interp_rows(P: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """The rows of ``P`` at fractional row indices ``idx`` >= 0, linearly interpolated and held
    at the last row beyond it: ``np.interp`` per column over the grid 0, 1, ..., the same
    arithmetic (slope times offset plus the left value), with one gather for all columns."""
    n = len(P)
    j = np.minimum(np.floor(idx).astype(np.intp), n - 2)
    left = P[j]
    out = (P[j + 1] - left) * (idx - j)[:, None] + left
    out[idx >= n - 1] = P[-1]
    return out


class MpcLogic:
    """One aircraft's MPC: keeps its route, side memory, command queue and warm starts."""

    reads_intents = True  # its neighbours' routes, plans and queued commands (agent.logic.Logic)

    def __init__(self, ac_id: int, speed: float, route: list[Pose], config: MpcLogicConfig,
                 initial: Pose | None = None):
        self.ac_id = ac_id
        self.speed = float(speed)
        self.cfg = config
        self.publishes_plan = config.variant == "sided"  # plan exchange is the sided variant's
        self.p = config.mpc
        self.route = RouteTracker(route)
        # The response delay and the autopilot's lag (its equivalent dead time), in whole steps
        self.delay_steps = int(round(config.nominal_delay_s / self.p.dt)) + int(round(config.response_lag_s / self.p.dt))
        # Commands issued but not yet acting (or not yet flown); the world's delay line starts wings-level (0).
        self.queue: deque[float] = deque([0.0] * self.delay_steps)
        # the delay the own flight shows (delay_estimate "observed"), and the commands it may reach back to
        self.dead_time = (DeadTimeEstimator(self.delay_steps, self.p.dt) if config.delay_estimate == "observed"
                          else None)
        self._issued: deque[float] = deque(maxlen=self.dead_time.max_steps if self.dead_time else 1)
        self.sides = ps.PassingSideMemory(self.p.rho)
        # neighbour -> when it chose the side it still announces, for a conflict this aircraft ended (_side)
        self._released: dict[int, float] = {}
        self._plans = None  # this step's (own plan, {neighbour: predicted plan}), extended (decide)
        self._buffer = ps.SIDE_BUFFER + config.separation_margin_m  # m beyond rho the side rows ask
        self._solvers: dict = {}
        self.fallbacks = 0  # failed solves flown on the previous plan
        # conflicts are looked for DETECT_HORIZON_FACTOR x 120 s ahead (the paper's N), whatever N
        self._detect_factor = max(1.0, ps.DETECT_HORIZON_FACTOR * PAPER_HORIZON / self.p.horizon)
        self._sigma: float | None = None
        self._last_plan: tuple[float, np.ndarray] | None = None
        self._last_u: np.ndarray | None = None
        self.plan_t0 = 0.0
        self._route_index = 0
        self.plan4d = flight_plan(initial, route, speed, self.p.max_turn_rate, self.p.dt) if initial else None
        # the flight plan's step at which the route ends (its last waypoint), for the cost "afd"
        self._route_end_k = None if self.plan4d is None else len(self.plan4d) - 1
        self._route_s = 0.0  # the aircraft's fractional step along the flight plan, at the last decision
        if config.solver == "sqp":
            self._solver(0)  # now, not at the first conflict: it compiles (or loads) the fast path's loops

    # -- helpers ------------------------------------------------------------------------------
    def _solver(self, m: int):
        """IPOPT: one NLP per intruder-slot count. SQP: one solver, sized to the rows of each step,
        so its warm start is the previous plan whatever the number of intruders."""
        if self.cfg.solver == "sqp":
            if "sqp" not in self._solvers:
                self._solvers["sqp"] = SqpSolver(self.p, self.speed, self.cfg.sqp)
            return self._solvers["sqp"]
        if m not in self._solvers:
            self._solvers[m] = MpcSolver(replace(self.p, max_intruders=m), self.speed)
        return self._solvers[m]

    def _unwrapped(self, sigma: float) -> float:
        if self._sigma is not None:
            sigma = self._sigma + math.remainder(sigma - self._sigma, 2 * math.pi)
        self._sigma = sigma
        return sigma

    def _flight_plan(self, t: float, pose: Pose) -> tuple[np.ndarray, np.ndarray]:
        """The route reference: the flight plan re-timed to where the aircraft is along it.

        The aircraft's along-route position is its projection on the planned 4-D trajectory; the
        reference runs from there at the aircraft's speed. Lag already accumulated is sunk (at
        constant speed it cannot be recovered), so the cost only sees the lag a manoeuvre adds.
        """
        N, dt = self.p.horizon, self.p.dt
        k_time = int(round((t - self.plan_t0) / dt))
        self._extend_plan(k_time + N + 2)
        lo = max(0, self._route_index - 2)
        hi = min(len(self.plan4d) - 1, k_time + 2)
        seg = self.plan4d[lo:hi + 1, :2]
        d = np.hypot(seg[:, 0] - pose.x, seg[:, 1] - pose.y)
        i = lo + int(np.argmin(d))
        i = min(i, len(self.plan4d) - 2)
        a, b = self.plan4d[i, :2], self.plan4d[i + 1, :2]
        f = float(min(max(np.dot([pose.x - a[0], pose.y - a[1]], b - a) / max(np.dot(b - a, b - a), 1e-9), 0.0), 1.0))
        s0 = i + f
        self._route_index = i
        self._route_s = s0
        ref = _interp_rows(self.plan4d, s0 + np.arange(N + 1))
        # headings next to the own (unwrapped) heading, so the cost never sees a 2 pi jump
        ref[:, 2] += pose.sigma - ref[0, 2] + math.remainder(ref[0, 2] - pose.sigma, 2 * math.pi)
        return ref, np.diff(ref[:, 2]) / dt

    def _extend_plan(self, need: int) -> None:
        if need > len(self.plan4d):
            last = self.plan4d[-1]
            more = np.arange(1, need - len(self.plan4d) + 1) * self.p.dt * self.speed
            ext = np.stack([last[0] + more * np.cos(last[2]), last[1] + more * np.sin(last[2]),
                            np.full(len(more), last[2])], axis=1)
            self.plan4d = np.vstack([self.plan4d, ext])

    def _reference(self, pose: Pose, waypoint: Pose | None, fixed: np.ndarray):
        """Reference states (N+1, 3) and controls (N,): the queued commands, then the intent path."""
        N, dt, umax = self.p.horizon, self.p.dt, self.p.max_turn_rate
        lead = rollout(pose.as_array(), fixed, self.speed, dt)
        start = Pose(*lead[-1])
        states, u = intent_path(start, waypoint, self.speed, umax, N - len(fixed), dt)
        return np.vstack([lead[:-1], states]), np.concatenate([fixed, u])

    def _previous_plan(self, t: float) -> np.ndarray | None:
        if self._last_plan is None:
            return None
        t0, plan = self._last_plan
        shift = int(round((t - t0) / self.p.dt))
        if shift < 0 or shift >= len(plan) - 1:
            return None
        tail = plan[shift:]
        step = tail[-1, :2] - tail[-2, :2]
        extra = tail[-1, :2] + np.arange(1, shift + 1)[:, None] * step
        return np.vstack([tail[:, :2], extra])

    # -- the decision -------------------------------------------------------------------------
    def decide(self, own: OwnState, tracks: list[Track]) -> Decision:
        p, N = self.p, self.p.horizon
        sided = self.cfg.variant == "sided"
        pose = Pose(own.x, own.y, self._unwrapped(own.sigma))
        if self.dead_time is not None:
            self._observe_delay(own.t, pose.sigma)
        waypoint = self.route.update(own)
        if waypoint is not None:  # unwrap the waypoint heading next to the own heading
            waypoint = Pose(waypoint.x, waypoint.y, pose.sigma + math.remainder(waypoint.sigma - pose.sigma, 2 * math.pi))
        fixed = np.array(self.queue if self.cfg.policy == "predict" else [], dtype=float)
        if self.cfg.reference == "route" and self.plan4d is not None:
            ref, ref_u = self._flight_plan(own.t, pose)
        else:
            ref, ref_u = self._reference(pose, waypoint, fixed)
        target = ref[N].copy()
        if not sided and waypoint is not None and np.hypot(waypoint.x - ref[N, 0], waypoint.y - ref[N, 1]) > 0 \
                and np.hypot(waypoint.x - pose.x, waypoint.y - pose.y) > N * self.speed * p.dt:
            target = waypoint.as_array()  # eq. (2): s_f is the waypoint while it lies beyond the horizon
        ref_cost = ref.copy()
        ref_cost[N] = target

        f = self._detect_factor if sided else 1.0
        # Only the neighbours that can come within the detection radius of the reference (which
        # starts off the aircraft's position when it is off its route) over the detection length
        # are predicted (agent.neighbours), and any with a kept side, whose side must be ended
        offset = math.hypot(ref[0, 0] - own.x, ref[0, 1] - own.y)
        look_ahead = f * N * p.dt
        # sides kept, and sides an equipped neighbour announces it keeps against this aircraft
        # (coordination: it is taken too, _coordinated): those neighbours are threats whatever their distance
        kept = set(self.sides.choices)
        if sided and self.cfg.coordination:
            kept |= {tr.ac_id for tr in tracks if tr.side is not None and tr.plan is not None}
        near = near_neighbours(own, tracks, look_ahead, p.rho + SKIP_MARGIN + offset, keep=kept)
        # of those, the ones no prediction can bring within rho + SKIP_MARGIN of the reference, over
        # the longer of the threat test's and the passing side's lengths, are neither threats nor
        # start a side (within rho + DETECT_MARGIN): not predicted (agent.neighbours.clear_of_reference)
        free = [tr for tr in near if tr.ac_id not in kept]
        reach = p.rho + max(SKIP_MARGIN, ps.DETECT_MARGIN)
        clear = clear_of_reference(ps.extend_straight(ref, max(f, self._detect_factor)), own.t, p.dt, free, reach)
        # with conflicts on the plans too, the own plan as well (of the neighbours clear of the reference)
        plan = self._previous_plan(own.t) if sided and self.cfg.plan_conflicts else None
        if plan is not None and any(clear):
            maybe = [tr for tr, c in zip(free, clear) if c]
            also = iter(clear_of_reference(ps.extend_straight(plan, max(f, self._detect_factor)), own.t, p.dt,
                                           maybe, reach))
            clear = [c and next(also) for c in clear]
        skipped = {tr.ac_id for tr, c in zip(free, clear) if c}
        near = [tr for tr in near if tr.ac_id not in skipped]
        # what each neighbour will fly (its plan, when it publishes one) and what it intends to fly
        preds = {tr.ac_id: predict_track(tr, own.t, p.max_turn_rate, N, p.dt, use_plan=sided) for tr in near}
        intents = {tr.ac_id: (predict_track(tr, own.t, p.max_turn_rate, N, p.dt, use_plan=False)
                              if sided and tr.plan is not None else preds[tr.ac_id]) for tr in near}
        ext_ref = ps.extend_straight(ref, f)
        ext_int = {i: ps.extend_straight(q, f) for i, q in intents.items()}  # also the passing side's
        ext_pred = {i: ext_int[i] if q is intents[i] else ps.extend_straight(q, f) for i, q in preds.items()}
        ext_plan = None if plan is None else ps.extend_straight(plan, f)
        threats = [tr for tr in near
                   if min(ps.closest_approach(ext_ref, ext_pred[tr.ac_id])[1],
                          ps.closest_approach(ext_ref, ext_int[tr.ac_id])[1],
                          math.inf if ext_plan is None else ps.closest_approach(ext_plan, ext_pred[tr.ac_id])[1])
                   < p.rho + SKIP_MARGIN or tr.ac_id in kept]
        if f != self._detect_factor:  # the passing side looks as far as detection does
            ext_ref = ps.extend_straight(ref, self._detect_factor)
            ext_int = {i: ps.extend_straight(q, self._detect_factor) for i, q in intents.items()}
            if plan is not None:
                ext_plan = ps.extend_straight(plan, self._detect_factor)
                ext_pred = {i: ps.extend_straight(q, self._detect_factor) for i, q in preds.items()}
        # the own plan and each neighbour's predicted plan, for the conflicts on the plans (PassingSideMemory)
        self._plans = None if ext_plan is None else (ext_plan, ext_pred)

        info: dict = {"solve_time_s": 0.0, "status": "reference", "threats": [t.ac_id for t in threats],
                      "predictions": preds}  # neighbour id -> predicted positions (N+1, 2), for recording
        on_ref = (math.hypot(pose.x - ref[0, 0], pose.y - ref[0, 1]) < ON_REFERENCE_M
                  and abs(pose.sigma - ref[0, 2]) < ON_REFERENCE_RAD and not len(fixed) or
                  (len(fixed) and _allclose(fixed, ref_u[:len(fixed)], atol=1e-9)
                   and math.hypot(pose.x - ref[0, 0], pose.y - ref[0, 1]) < ON_REFERENCE_M
                   and abs(pose.sigma - ref[0, 2]) < ON_REFERENCE_RAD))
        if not threats and on_ref:
            for sol in self._solvers.values():
                sol.reset()
            for tr in near:
                self._side(own, tr, ext_ref, ext_int[tr.ac_id])
            plan_u, plan_states = ref_u, ref
        else:
            plan_u, plan_states, info = self._solve(own, pose, ref_cost, ref_u, fixed, threats, preds, info, intents,
                                                    ext_ref, ext_int)

        k = 0 if self.cfg.policy == "common" else min(self.delay_steps, N - 1)
        cmd = float(min(max(plan_u[k], -p.max_turn_rate), p.max_turn_rate))
        if self.delay_steps:
            self.queue.append(cmd)
            self.queue.popleft()
        if self.dead_time is not None:
            self.dead_time.issued(own.t, cmd)
            self._issued.append(cmd)
            info["delay_steps"] = self.delay_steps
            info["delay_consistent"] = self.dead_time.consistent
        self._last_plan = (own.t, plan_states)
        self._last_u = np.asarray(plan_u, dtype=float)
        return Decision(turn_rate=cmd, plan_u=plan_u, plan_states=plan_states, info=info)

    def _observe_delay(self, t: float, heading: float) -> None:
        """Re-read the delay from the own flight; on a change, the commands on their way are the last
        ones issued (0 before the first: the world's delay line starts wings level)."""
        self.dead_time.observe(t, heading)
        d = self.dead_time.estimate()
        if d != self.delay_steps:
            past = list(self._issued)[-d:] if d else []
            self.queue = deque([0.0] * (d - len(past)) + past)
            self.delay_steps = d

    def _side(self, own, tr, ext_ref, ext_intent) -> ps.SideChoice | None:
        """Start, keep, re-choose or end the passing side against one neighbour, from the own
        reference and its intent path, both extended to the detection length. One that publishes
        its plan is equipped: the pair rule says who gives way. One that does not is given way to."""
        cooperative = tr.plan is not None
        give_way = not cooperative or ps.gives_way(
            (own.x, own.y), (math.cos(own.sigma), math.sin(own.sigma)), (tr.x, tr.y), (tr.vx, tr.vy),
            self.ac_id, tr.ac_id)
        held = tr.ac_id in self.sides.choices
        plans = None if self._plans is None else (self._plans[0], self._plans[1][tr.ac_id])
        choice = self.sides.update(own.t, tr.ac_id, ext_ref, ext_intent, give_way,
                                   np.array([own.x - tr.x, own.y - tr.y]), cooperative, plans)
        if self.cfg.coordination:
            if tr.side is None:
                self._released.pop(tr.ac_id, None)
            elif cooperative:
                if held and choice is None:  # ended here: the other's side of this encounter is not taken again
                    self._released[tr.ac_id] = tr.side[3]
                choice = self._coordinated(tr, choice)
        return choice

    def _coordinated(self, tr: Track, mine: ps.SideChoice | None) -> ps.SideChoice | None:
        """Coordinated sides of an equipped pair. Each aircraft chooses by the same rules, but on its
        own reference against the other's intent path, at the tick it detects the conflict: once the
        aircraft of a dense traffic left their routes the two choices disagreed (one half-plane each,
        the pair passing neither way) or only one aircraft had any (docs/mpc.md). Now an aircraft
        with no side takes the one the other announces, a side taken follows the other's changes
        (a switch, ``_switch_infeasible``), and of two sides chosen the other way round the pair's
        leader's (the lower id) is kept and the other aircraft takes it. The side taken is the
        other's half-plane seen from here: the same orientation about the reversed track."""
        o, tx, ty, since = tr.side
        t_hat = np.array([-tx, -ty])
        if mine is None:
            if self._released.get(tr.ac_id) == since:
                return None  # this aircraft ended the conflict; the other ends it by its own rule
        elif mine.adopted:
            if mine.orientation == o and mine.since == since and np.array_equal(mine.t_hat, t_hat):
                return mine  # taken already; a side taken follows the other's changes
        elif self.ac_id < tr.ac_id or mine.orientation == o:
            return mine  # the pair's leader keeps its own; a side the same way round is kept
        # ended when passed or when the two plans separate: this aircraft's own intent path may not
        # show the conflict the other one saw
        theirs = ps.SideChoice(int(o), float(since), t_hat, True, adopted=True, by_plan=True)
        self.sides.choices[tr.ac_id] = theirs
        return theirs

    def passing_sides(self) -> list[tuple[int, int, float, float, float]]:
        """The sides this aircraft chose against aircraft known to be equipped, published for
        coordination (agent.logic.Logic, Intent.sides). Not a side chosen before the other's first
        plan arrived: the pair rule chooses again when it does (agent.passing_side). Not a side taken
        from the other: announced back, a side one of them had ended came back to it."""
        return [(i, c.orientation, float(c.t_hat[0]), float(c.t_hat[1]), c.since)
                for i, c in self.sides.choices.items() if c.cooperative and not c.adopted]

    def _solve(self, own, pose, ref, ref_u, fixed, threats, preds, info, intents, ext_ref, ext_int):
        """Solve eq. (2) against the threats.

        Sided variant, one or two rows sets ("slots") per threat. An intruder without a plan gets
        one: the full rho against its intent path. An equipped intruder (it publishes its plan)
        gets two: its share, SHARE * rho, against its intent path (what it would fly without
        avoiding), and the full rho against its plan. When both aircraft do their share the two
        sets agree; when the other does less, the second set makes up for it. Predicting an
        equipped neighbour by its plan alone oscillates (each plans to let the other avoid).
        """
        p = self.p
        sided = self.cfg.variant == "sided"
        if not sided:
            q = np.stack([preds[tr.ac_id] for tr in threats]) if threats else np.zeros((0, p.horizon + 1, 2))
            sol = self._solver(len(threats)).solve(pose.as_array(), ref, q, fixed_u=fixed, init_u=ref_u)
            return self._finish(sol, pose, info)
        window = self._previous_plan(own.t)
        window = ref if window is None else window
        qs, ns, hs, owners = [], [], [], []
        for i, tr in enumerate(threats):
            choice = self._side(own, tr, ext_ref, ext_int[tr.ac_id])
            funnel = self.cfg.funnel_rho if tr.plan is None else self.cfg.funnel_rho_equipped
            slots = [(preds[tr.ac_id], p.rho)]
            if tr.plan is not None:
                share_ref = intents[tr.ac_id]
                if self.cfg.share_reference == "route" and tr.waypoint is not None:
                    share_ref = on_route_line(preds[tr.ac_id], tr.waypoint)
                slots.append((share_ref, SHARE * p.rho))
            for q_j, required in slots:
                qs.append(q_j)
                owners.append((i, required, funnel))
                if choice is None:
                    ns.append(np.zeros(2))
                    hs.append(np.full(p.horizon + 1, np.nan))
                else:
                    n, h = ps.side_rows(window, q_j, choice, p.rho, funnel=funnel, required=required,
                                        shape=self.cfg.side_shape, buffer=self._buffer)
                    ns.append(n)
                    hs.append(h)
        q = np.stack(qs) if qs else np.zeros((0, p.horizon + 1, 2))
        normals, offsets = (np.stack(ns), np.stack(hs)) if qs else (None, None)
        solver = self._solver(len(qs))
        weights = self._weights()
        sol = solver.solve(pose.as_array(), ref, q, normals, offsets, fixed_u=fixed, init_u=ref_u, weights=weights)
        # Switch sides only against an intruder that does not publish a plan: an equipped pair
        # agrees on its sides by the shared rule, and a one-sided switch would break the agreement.
        # The kept side counts as infeasible by its band alone: a longer funnel often cannot be met
        # at the tick the side is chosen, and switching there cost up to 2 km (docs/results/funnel_partial).
        if len(threats) == 1 and threats[0].plan is None and threats[0].ac_id in self.sides.choices \
                and ps.band_slack(sol.side_slack_m, hs[0], p.rho, self._buffer) > ps.INFEASIBLE_SLACK:
            # The kept side is infeasible: switch only if the other side is feasible (all its rows).
            kept = self.sides.choices[threats[0].ac_id]
            flipped_n, flipped_h = ps.side_rows(ref, q[0], ps.SideChoice(-kept.orientation, own.t, kept.t_hat), p.rho,
                                                funnel=self.cfg.funnel_rho, shape=self.cfg.side_shape,
                                                buffer=self._buffer)  # only without a plan (above)
            saved = solver.save_warm()
            solver.reset()
            alt = solver.solve(pose.as_array(), ref, q, flipped_n[None], flipped_h[None], fixed_u=fixed, init_u=ref_u,
                               weights=weights)
            if alt.side_slack_m.max() <= ps.INFEASIBLE_SLACK and alt.slack_m2.max() <= sol.slack_m2.max() + 1.0:
                self.sides.flip(threats[0].ac_id, own.t)
                info["side_switch"] = True
                sol = alt
            else:
                solver.restore_warm(saved)
        elif self.cfg.coordination and len(threats) > 1 and sol.success and sol.side_slack_m.max() > ps.INFEASIBLE_SLACK:
            sol = self._switch_infeasible(own, pose, ref, ref_u, fixed, threats, window, q, ns, hs, owners, sol,
                                          solver, weights, info)
        return self._finish(sol, pose, info)

    def _switch_infeasible(self, own, pose, ref, ref_u, fixed, threats, window, q, ns, hs, owners, sol, solver,
                           weights, info):
        """Against several threats: the side whose band (the full offset, ``ps.band_slack``) the
        plan misses by the most, when that is more than INFEASIBLE_SLACK, is switched if the plan
        with the other side misses every row by at most INFEASIBLE_SLACK, or by at most half as much
        as now. In dense traffic sides chosen one intruder at a time, each by the pair rules,
        combined into rows that no plan could meet (missed by 2-12 km for minutes), and the aircraft
        circled at the turn-rate limit (docs/mpc.md, "Many aircraft"). An equipped neighbour's side is switched only by the
        pair's leader (the lower id) or while the other announces none: coordination carries the
        switch to the other aircraft (``_coordinated``)."""
        p = self.p
        xy = sol.states[:, :2]
        missed = np.zeros(len(threats))
        for j, (i, required, _) in enumerate(owners):
            band = hs[j][1:] >= required + self._buffer - 1e-9  # the full offset (ps.band_slack); NaN: no row
            if band.any():
                viol = hs[j][1:][band] - (xy[1:][band] - q[j][1:, :2][band]) @ ns[j]
                missed[i] = max(missed[i], float(viol.max()))
        for i, tr in enumerate(threats):
            kept = self.sides.choices.get(tr.ac_id)
            if kept is None or (tr.plan is not None and tr.side is not None and self.ac_id > tr.ac_id):
                missed[i] = 0.0  # nothing to switch, or the other aircraft leads the pair's side
        i = int(np.argmax(missed)) if len(missed) else 0
        if not len(missed) or missed[i] <= ps.INFEASIBLE_SLACK:
            return sol
        tr, kept = threats[i], self.sides.choices[threats[i].ac_id]
        # chosen here now: no longer one taken from the other aircraft (so it is announced)
        other = replace(kept, orientation=-kept.orientation, since=own.t, adopted=False)
        normals, offsets = np.stack(ns), np.stack(hs)
        for j, (k, required, funnel) in enumerate(owners):
            if k == i:
                normals[j], offsets[j] = ps.side_rows(window, q[j], other, p.rho, funnel=funnel, required=required,
                                                      shape=self.cfg.side_shape, buffer=self._buffer)
        saved = solver.save_warm()
        solver.reset()
        alt = solver.solve(pose.as_array(), ref, q, normals, offsets, fixed_u=fixed, init_u=ref_u, weights=weights)
        now = float(sol.side_slack_m.max())
        if alt.success and float(alt.side_slack_m.max()) <= max(ps.INFEASIBLE_SLACK, 0.5 * now):
            self.sides.choices[tr.ac_id] = other  # the pair's if this aircraft leads
            info["side_switch"] = True
            return alt
        solver.restore_warm(saved)
        return sol

    def _weights(self):
        """This step's residual weights for the cost "afd": the plan ends where the route does, if
        that is within the horizon, and an offset left there is rejoined over the rest of the route
        (agent.mpc.afd_weights). None: the solver's own (the cost "track", or no flight plan)."""
        if self.p.cost != "afd" or self._route_end_k is None:
            return None
        N, dt = self.p.horizon, self.p.dt
        to_end = self._route_end_k - self._route_s  # steps until the reference reaches the route's end
        if to_end >= N:
            return afd_weights(self.p, self.speed, N, (to_end - N) * self.speed * dt)
        return afd_weights(self.p, self.speed, int(math.floor(to_end)), REJOIN_MIN_M)

    def _finish(self, sol, pose, info):
        p = self.p
        if not sol.success:
            # A failed solve returns no usable plan: keep flying the previous one, shifted (or, on
            # the first solve, the initial guess), counted and reported in the command's status.
            info["fallback"] = sol.status
            self.fallbacks += 1
            if self._last_plan is not None and self._last_u is not None:
                u = np.append(self._last_u[1:], self._last_u[-1])
                sol.u, sol.states = u, rollout(pose.as_array(), u, self.speed, p.dt)
        info.update(solve_time_s=sol.solve_time_s, iterations=sol.iterations,
                    status=("fallback:" + sol.status) if "fallback" in info else sol.status,
                    max_slack_m2=float(sol.slack_m2.max()), max_side_slack_m=float(sol.side_slack_m.max()),
                    sides={k: v.orientation for k, v in self.sides.choices.items()})
        return sol.u, sol.states, info
