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
from agent.prediction import intent_path
from agent.route import RouteTracker
from agent.types import Decision, OwnState, Pose, Track, TrackPlan
from bus_schemas import messages as msg


SIDED_R = 1e9  # control-difference weight of the default variant (ours, tuned on the paper grid)
SIDED_CROSS_RATIO = 0.01  # cross-track share of Q in the default variant (ours, tuned on the paper grid)


class RouteFollower:
    """An unequipped aircraft: it flies its route (Dubins path to the next waypoint)."""

    def __init__(self, speed: float, route: list[Pose], max_turn_rate: float):
        self.speed, self.route, self.umax = speed, RouteTracker(route), max_turn_rate

    def decide(self, own: OwnState, tracks: list[Track]) -> Decision:
        wp = self.route.update(own)
        states, u = intent_path(own.pose, wp, self.speed, self.umax, 1)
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
                  cross_ratio=float(prm.get("cross_ratio", SIDED_CROSS_RATIO if sided else 1.0)))
    return MpcLogicConfig(variant=variant, policy=cfg.policy, nominal_delay_s=cfg.nominal_delay_s,
                          reference=str(prm.get("reference", "route" if sided else "intent")), mpc=mpc,
                          solver=str(prm.get("solver", default_solver(variant))),
                          sqp=replace(SqpSettings(), max_iter=int(prm.get("sqp_max_iter", SqpSettings().max_iter)),
                                      step_tol_deg=float(prm.get("sqp_step_tol_deg", SqpSettings().step_tol_deg))))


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
        self._intents: dict[int, list[msg.Intent]] = {}  # newest last, at most two kept
        self.last_decision: Decision | None = None

    def on_intent(self, intent: msg.Intent) -> None:
        if intent.ac_id == self.cfg.ac_id:
            return
        lst = self._intents.setdefault(intent.ac_id, [])
        lst.append(intent)
        lst.sort(key=lambda m: m.t)
        del lst[:-2]

    def _intent_before(self, ac_id: int, t: float) -> msg.Intent | None:
        usable = [m for m in self._intents.get(ac_id, []) if m.t < t]
        return usable[-1] if usable else None

    def tracks(self, t: float, observations: list[msg.Observation]) -> list[Track]:
        out = []
        for o in observations:
            it = self._intent_before(o.target, t)
            wp = plan = None
            queued: tuple[float, ...] = ()
            if it is not None:
                if 0 <= it.next_wp < len(it.route):
                    w = it.route[it.next_wp]
                    wp = Pose(w.x, w.y, w.sigma)
                if it.plan is not None:
                    plan = TrackPlan(it.plan.t0, it.plan.dt, np.asarray(it.plan.xy, dtype=float))
                queued = tuple(it.queued_turn_rates)
            out.append(Track(o.target, o.t, o.x, o.y, o.vx, o.vy, wp, plan, queued))
        return out

    def step(self, state: msg.AircraftState, observations: list[msg.Observation]
             ) -> tuple[msg.Command, msg.Intent]:
        own = OwnState(state.t, state.x, state.y, state.sigma, state.speed)
        d = self.logic.decide(own, self.tracks(state.t, observations))
        self.last_decision = d
        cfg = self.cfg
        cmd = msg.Command(cfg.run, cfg.ac_id, state.t, float(d.turn_rate),
                          float(d.info.get("solve_time_s", 0.0)), str(d.info.get("status", ""))[:64])
        plan = None
        if d.plan_states is not None and cfg.equipped and cfg.logic == "mpc" and \
                cfg.params.get("variant", "sided") == "sided":
            plan = msg.Plan(state.t, 1.0, [(float(x), float(y)) for x, y in d.plan_states[:, :2]])
        route_tracker = getattr(self.logic, "route", None)
        next_wp = route_tracker.index if route_tracker is not None else 0
        queued = [float(u) for u in getattr(self.logic, "queue", [])]
        intent = msg.Intent(cfg.run, cfg.ac_id, state.t, cfg.speed, list(cfg.route),
                            min(next_wp, len(cfg.route)), plan, queued)
        return cmd, intent


def heading_deg(sigma: float) -> float:
    return (90.0 - math.degrees(sigma)) % 360.0
