"""One aircraft's decision loop, free of transport: messages in, command and intent out.

Estimator: the own state comes from the aircraft's navigation (the world's ``AircraftState``);
each neighbour's track is its latest observation (noisy) plus its latest published intent.
Controller: the configured logic.

Timing rule (what makes lock-step runs deterministic over any transport): at tick t an agent uses
the neighbours' intents published at ticks before t, never one published during tick t.
"""
from __future__ import annotations

import math

import numpy as np

from agent.mpc_logic import MpcLogic, MpcLogicConfig
from agent.passing_side import FUNNEL, FUNNEL_EQUIPPED
from agent.prediction import intent_turn_rates, plan_positions
from agent.route import RouteTracker
from agent.types import Decision, OwnState, Pose, Track, TrackPlan
from bus_schemas import messages as msg


SIDED_R = 1e9  # control-difference weight of the default variant (ours, tuned on the paper grid)
SIDED_CROSS_RATIO = 0.01  # cross-track share of Q in the default variant (ours, tuned on the paper grid)
# Turn-rate change per second of the default variant (ours; deg/s per s): a full reversal from
# +2 to -2 deg/s takes 2 s. At 120 kt, 2 deg/s is a 12.4 deg bank, so this asks a roll rate of
# about 12 deg/s. 1 deg/s per s (JSBSim's DHC-6 behind world/sitl slews its bank at 5 deg/s, about
# 0.8) cost 4 % of HMD in an encounter detected late (CPA 150 s after the start, 3186 m against
# 3311 m: tests/test_encounters.py); 2 cost 1 %. Without a limit, two equipped aircraft answering
# each other's last plan fell into a period-2 cycle of full reversals (benchmarks/reversals.py).
SIDED_TURN_ACCEL_DEG = 2.0
# A neighbour's plan is predicted by the mean of its last two plans when they are at most this far
# apart (s). Two equipped aircraft that each answer the other's latest plan at the same tick form a
# synchronous (Jacobi) best-response iteration; in 6 of the 8 all-equipped quick-delay encounters
# it settled into a period-2 cycle (each plan flipping between "I avoid" and "you avoid"), which
# the turn-rate limit alone only shrank to +-0.5 deg/s. The mean is that iteration relaxed by 1/2,
# the standard damping of a period-2 mode; a genuine change of plan is seen at half weight for one
# tick (ours; benchmarks/reversals.py).
PLAN_MEAN_MAX_GAP_S = 1.5


class RouteFollower:
    """An unequipped aircraft: it flies its route (Dubins path to the next waypoint)."""

    def __init__(self, speed: float, route: list[Pose], max_turn_rate: float):
        self.speed, self.route, self.umax = speed, RouteTracker(route), max_turn_rate

    def decide(self, own: OwnState, tracks: list[Track]) -> Decision:
        wp = self.route.update(own)
        u = intent_turn_rates(own.pose, wp, self.speed, self.umax, 1)
        return Decision(turn_rate=float(u[0]), info={"status": "route"})


def mpc_config(cfg: msg.AgentConfig) -> MpcLogicConfig:
    """The MPC settings of an AgentConfig: its ``params`` override the variant's defaults
    (variant, solver, horizon, r, cross_ratio, disk, reference)."""
    from dataclasses import replace

    from agent.mpc import MpcParams
    from agent.sqp import SqpSettings

    prm = cfg.params
    variant = str(prm.get("variant", "sided"))
    sided = variant == "sided"
    horizon = prm.get("horizon", MpcParams().horizon)
    if isinstance(horizon, float) and horizon.is_integer():
        horizon = int(horizon)
    mpc = replace(MpcParams(), max_turn_rate=cfg.max_turn_rate, horizon=horizon,
                  r=float(prm.get("r", SIDED_R if sided else MpcParams().r)),
                  disk_constraints=bool(prm.get("disk", not sided)),
                  cross_ratio=float(prm.get("cross_ratio", SIDED_CROSS_RATIO if sided else 1.0)),
                  max_turn_accel=_turn_accel(prm.get("turn_accel_deg", SIDED_TURN_ACCEL_DEG if sided else 0.0)))
    return MpcLogicConfig(variant=variant, policy=cfg.policy, nominal_delay_s=cfg.nominal_delay_s,
                          reference=str(prm.get("reference", "route" if sided else "intent")), mpc=mpc,
                          solver=str(prm.get("solver", default_solver(variant))),
                          funnel_rho=float(prm.get("funnel_rho", FUNNEL)),
                          funnel_rho_equipped=float(prm.get("funnel_rho_equipped", FUNNEL_EQUIPPED)),
                          sqp=_sqp_settings(prm))


def _sqp_settings(prm: dict):
    """The SQP settings among the logic parameters (sqp_max_iter, sqp_step_tol_deg,
    sqp_block_fine, sqp_block_len, sqp_compiled); the others keep SqpSettings' defaults."""
    from dataclasses import replace

    from agent.sqp import SqpSettings

    d = SqpSettings()
    out = replace(d, max_iter=int(prm.get("sqp_max_iter", d.max_iter)),
                  step_tol_deg=float(prm.get("sqp_step_tol_deg", d.step_tol_deg)),
                  block_fine=int(prm.get("sqp_block_fine", d.block_fine)),
                  block_len=int(prm.get("sqp_block_len", d.block_len)),
                  compiled=prm.get("sqp_compiled", d.compiled))
    if not isinstance(out.compiled, bool):
        raise ValueError(f"sqp_compiled must be true or false, got {out.compiled!r}")
    if out.block_fine < 1 or out.block_len < 1:
        raise ValueError(f"sqp_block_fine and sqp_block_len must be integers >= 1, got {out.block_fine}, {out.block_len}")
    return out


def _turn_accel(deg_per_s2) -> float | None:
    """The logic parameter ``turn_accel_deg`` (deg/s per s; 0 = no limit) in rad/s per s."""
    value = float(deg_per_s2)
    if not (math.isfinite(value) and value >= 0.0):
        raise ValueError(f"turn_accel_deg must be a finite number >= 0 (deg/s per s), got {deg_per_s2!r}")
    return math.radians(value) if value > 0.0 else None


def default_solver(variant: str) -> str:
    """The fast SQP path for the sided variant; IPOPT for eq. (2) as printed (its disk is not convex)."""
    return "sqp" if variant == "sided" else "ipopt"


def make_logic(cfg: msg.AgentConfig):
    route = [Pose(w.x, w.y, w.sigma) for w in cfg.route]
    if cfg.logic == "none" or not cfg.equipped:
        return RouteFollower(cfg.speed, route, cfg.max_turn_rate)
    if cfg.logic == "mpc":
        return MpcLogic(cfg.ac_id, cfg.speed, route, mpc_config(cfg),
                        Pose(cfg.initial.x, cfg.initial.y, cfg.initial.sigma))
    if cfg.logic == "acasxu":
        from agent.acasxu.logic import AcasXuLogic

        return AcasXuLogic.from_config(cfg)
    raise ValueError(f"AgentConfig.logic: unknown logic {cfg.logic!r}")


class AgentCore:
    def __init__(self, cfg: msg.AgentConfig):
        self.cfg = cfg
        self.logic = make_logic(cfg)
        # only the MPC uses what its neighbours announce (their plans, routes, queued turn rates)
        self.reads_intents = isinstance(self.logic, MpcLogic)
        self.reads_tracks = not isinstance(self.logic, RouteFollower)  # it flies its route, blind
        self._intents: dict[int, list[msg.Intent]] = {}  # newest last, at most three kept
        self.last_decision: Decision | None = None

    def on_intent(self, intent: msg.Intent) -> None:
        if intent.ac_id == self.cfg.ac_id:
            return
        lst = self._intents.setdefault(intent.ac_id, [])
        lst.append(intent)
        lst.sort(key=lambda m: m.t)
        del lst[:-3]  # the two before this tick, and one that may have come during it

    @staticmethod
    def _xy(plan: msg.Plan) -> np.ndarray:
        """A plan's points (n, 2) as a read-only float array. A decoded plan's already are (wire
        format 4; no copy), so only a plan built otherwise (points as a list) is converted."""
        xy = np.asarray(plan.xy, dtype=float)
        xy.flags.writeable = False
        return xy

    def _intents_before(self, ac_id: int, t: float) -> list[msg.Intent]:
        return [m for m in self._intents.get(ac_id, []) if m.t < t][-2:]

    def _plan(self, usable: list[msg.Intent]) -> TrackPlan | None:
        """The newest usable plan, averaged with the one before it (``PLAN_MEAN_MAX_GAP_S``)."""
        new = usable[-1].plan
        if new is None:
            return None
        xy = self._xy(new)
        if len(usable) == 2 and usable[0].plan is not None and len(usable[0].plan.xy) >= 2 and \
                len(xy) >= 2 and usable[1].t - usable[0].t <= PLAN_MEAN_MAX_GAP_S:
            old = usable[0].plan
            times = new.t0 + np.arange(len(xy)) * new.dt
            xy = 0.5 * (xy + plan_positions(old.t0, old.dt, self._xy(old), times))
        return TrackPlan(new.t0, new.dt, xy)

    def tracks(self, t: float, observations: list[msg.Observation]) -> list[Track]:
        out = []
        for o in observations:
            usable = self._intents_before(o.target, t)
            wp = plan = None
            queued: tuple[float, ...] = ()
            if usable:
                it = usable[-1]
                if 0 <= it.next_wp < len(it.route):
                    w = it.route[it.next_wp]
                    wp = Pose(w.x, w.y, w.sigma)
                plan = self._plan(usable)
                queued = tuple(it.queued_turn_rates)
            out.append(Track(o.target, o.t, o.x, o.y, o.vx, o.vy, wp, plan, queued))
        return out

    def step(self, state: msg.AircraftState, observations: list[msg.Observation]
             ) -> tuple[msg.Command, msg.Intent]:
        own = OwnState(state.t, state.x, state.y, state.sigma, state.speed)
        d = self.logic.decide(own, self.tracks(state.t, observations) if self.reads_tracks else [])
        self.last_decision = d
        cfg = self.cfg
        cmd = msg.Command(cfg.run, cfg.ac_id, state.t, float(d.turn_rate),
                          float(d.info.get("solve_time_s", 0.0)), str(d.info.get("status", ""))[:64])
        plan = None
        if d.plan_states is not None and cfg.equipped and cfg.logic == "mpc" and \
                cfg.params.get("variant", "sided") == "sided":
            xy = np.array(d.plan_states[:, :2], dtype=float)  # a copy: the message is immutable
            xy.flags.writeable = False
            plan = msg.Plan(state.t, 1.0, xy)
        route_tracker = getattr(self.logic, "route", None)
        next_wp = route_tracker.index if route_tracker is not None else 0
        queued = [float(u) for u in getattr(self.logic, "queue", [])]
        intent = msg.Intent(cfg.run, cfg.ac_id, state.t, cfg.speed, list(cfg.route),
                            min(next_wp, len(cfg.route)), plan, queued)
        return cmd, intent


def heading_deg(sigma: float) -> float:
    return (90.0 - math.degrees(sigma)) % 360.0
