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

from agent.logic import LogicSetup, build_logic
from agent.neighbours import fastest_step
from agent.prediction import intent_turn_rates, plan_positions
from agent.route import RouteTracker
from agent.types import Decision, MeanPlan, OwnState, Pose, Track, TrackPlan
from bus_schemas import messages as msg


# A neighbour's plan is predicted by the mean of its last two plans when they are at most this far
# apart (s). Two equipped aircraft that each answer the other's latest plan at the same tick form a
# synchronous (Jacobi) best-response iteration; in 6 of the 8 all-equipped quick-delay encounters
# it settled into a period-2 cycle (each plan flipping between "I avoid" and "you avoid"), which
# the turn-rate limit alone only shrank to +-0.5 deg/s. The mean is that iteration relaxed by 1/2,
# the standard damping of a period-2 mode; a genuine change of plan is seen at half weight for one
# tick (ours; benchmarks/reversals.py).
PLAN_MEAN_MAX_GAP_S = 1.5
# s: a neighbour's newest intent older than this no longer gives its plan or its queued commands (its
# route still stands). At 1 Hz an intent is 1 s old when read; in real time one may come a tick late
# (agent/session.py). A neighbour whose agent is gone for longer is predicted from what is observed,
# by its intent path, and is given way to as an unequipped one (agent.mpc_logic: full rho, no share),
# rather than trusted to fly a plan it no longer updates (ours, issue 31).
PLAN_MAX_AGE_S = 3.0


class RouteFollower:
    """An unequipped aircraft: it flies its route (Dubins path to the next waypoint), blind."""

    reads_tracks = False
    reads_intents = False
    publishes_plan = False

    def __init__(self, speed: float, route: list[Pose], max_turn_rate: float):
        self.speed, self.route, self.umax = speed, RouteTracker(route), max_turn_rate

    def decide(self, own: OwnState, tracks: list[Track]) -> Decision:
        wp = self.route.update(own)
        u = intent_turn_rates(own.pose, wp, self.speed, self.umax, 1)
        return Decision(turn_rate=float(u[0]), info={"status": "route"})


def build_route_follower(setup: LogicSetup, settings) -> RouteFollower:
    """The factory of the logic ``none`` (bus_schemas.logics)."""
    return RouteFollower(setup.speed, list(setup.route), setup.max_turn_rate)


class AgentCore:
    def __init__(self, cfg: msg.AgentConfig, session: str = ""):
        self.cfg, self.session = cfg, session  # session: its agent process, stamped on its intents
        self.logic = build_logic(cfg)
        # what the logic asks for (agent.logic.Logic): a route follower flies blind, and only a
        # logic that uses what its neighbours announce (plans, routes, queued turn rates) is sent them
        self.reads_intents = bool(getattr(self.logic, "reads_intents", False))
        self.reads_tracks = bool(getattr(self.logic, "reads_tracks", True))
        self.publishes_plan = bool(getattr(self.logic, "publishes_plan", False))
        self._intents: dict[int, list[msg.Intent]] = {}  # newest last, at most three kept
        self._fastest: dict[int, float] = {}  # id of a plan in _intents -> its fastest step (m/s)
        self.last_decision: Decision | None = None

    def on_intent(self, intent: msg.Intent) -> None:
        if intent.ac_id == self.cfg.ac_id:
            return
        before = self._intents.get(intent.ac_id, [])
        # the two before this tick, and one that may have come during it; the same tick again (a
        # resend) replaces the one held
        lst = sorted([m for m in before if m.t != intent.t] + [intent], key=lambda m: m.t)[-3:]
        self._intents[intent.ac_id] = lst
        for old in before:  # a plan no longer held: its cached fastest step goes with it
            if old.plan is not None and not any(old is m for m in lst):
                self._fastest.pop(id(old.plan), None)

    def _plan_fastest(self, plan: msg.Plan) -> float:
        """A received plan's fastest step (m/s; 0 for one point), once per plan: each is read for
        two ticks, and by the neighbour filters of every tick (agent.neighbours.plan_speed)."""
        v = self._fastest.get(id(plan))  # the plan is held by _intents while its id is a key here
        if v is None:
            xy = self._xy(plan)
            v = self._fastest[id(plan)] = fastest_step(xy, plan.dt) if len(xy) >= 2 else 0.0
        return v

    @staticmethod
    def _xy(plan: msg.Plan) -> np.ndarray:
        """A plan's points (n, 2) as a read-only float array. A decoded plan's already are (wire
        format 4; no copy), so only a plan built otherwise (points as a list) is converted."""
        xy = np.asarray(plan.xy, dtype=float)
        xy.flags.writeable = False
        return xy

    def _intents_before(self, ac_id: int, t: float) -> list[msg.Intent]:
        return [m for m in self._intents.get(ac_id, []) if m.t < t][-2:]

    def _plan(self, usable: list[msg.Intent]) -> TrackPlan | MeanPlan | None:
        """The newest usable plan, averaged with the one before it (``PLAN_MEAN_MAX_GAP_S``) when
        its points are first read (``MeanPlan``)."""
        new = usable[-1].plan
        if new is None:
            return None
        xy = self._xy(new)
        if len(usable) == 2 and usable[0].plan is not None and len(usable[0].plan.xy) >= 2 and \
                len(xy) >= 2 and usable[1].t - usable[0].t <= PLAN_MEAN_MAX_GAP_S:
            old = usable[0].plan

            def mean(xy=xy, old=old, new=new):
                times = new.t0 + np.arange(len(xy)) * new.dt
                return 0.5 * (xy + plan_positions(old.t0, old.dt, self._xy(old), times))

            # the mean's steps are the means of the two plans' (the older one's interpolated, no faster)
            return MeanPlan(new.t0, new.dt, mean, 0.5 * (self._plan_fastest(new) + self._plan_fastest(old)))
        return TrackPlan(new.t0, new.dt, xy, self._plan_fastest(new))

    def tracks(self, t: float, observations: list[msg.Observation]) -> list[Track]:
        out = []
        for o in observations:
            usable = self._intents_before(o.target, t)
            wp = plan = None
            queued: tuple[float, ...] = ()
            sense, since = 0, 0.0
            side = None
            if usable:
                it = usable[-1]
                if 0 <= it.next_wp < len(it.route):
                    w = it.route[it.next_wp]
                    wp = Pose(w.x, w.y, w.sigma)
                if t - it.t <= PLAN_MAX_AGE_S:
                    plan = self._plan(usable)
                    queued = tuple(it.queued_turn_rates)
                sense, since = it.sense, it.sense_since
                side = next(((p.orientation, p.t_hat_x, p.t_hat_y, p.since) for p in it.sides
                             if p.other == self.cfg.ac_id), None)
            out.append(Track(o.target, o.t, o.x, o.y, o.vx, o.vy, wp, plan, queued, sense, since, side))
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
        if d.plan_states is not None and self.publishes_plan:
            xy = np.array(d.plan_states[:, :2], dtype=float)  # a copy: the message is immutable
            xy.flags.writeable = False
            plan = msg.Plan(state.t, 1.0, xy)
        route_tracker = getattr(self.logic, "route", None)
        next_wp = route_tracker.index if route_tracker is not None else 0
        queued = [float(u) for u in getattr(self.logic, "queue", [])]
        intent = msg.Intent(cfg.run, cfg.ac_id, state.t, cfg.speed, list(cfg.route),
                            min(next_wp, len(cfg.route)), plan, queued, cfg.epoch, self.session,
                            int(getattr(self.logic, "sense", 0)), float(getattr(self.logic, "sense_since", 0.0)),
                            self._sides())
        return cmd, intent

    def _sides(self) -> list[msg.PassingSide]:
        sides = getattr(self.logic, "passing_sides", None)
        return [] if sides is None else [msg.PassingSide(int(o), int(s), float(x), float(y), float(t))
                                         for o, s, x, y, t in sides()]


def heading_deg(sigma: float) -> float:
    return (90.0 - math.degrees(sigma)) % 360.0
