"""What is true: the aircraft's dynamics, their response delays, what each sees of the others.

The world owns the truth. Agents send it turn-rate commands; each command acts after the
aircraft's response delay (a per-aircraft delay line); the world advances the paper's unicycle
model (paper §II-A) and reports each aircraft its own state and noisy observations of the others.
It records the true trajectories and scores them at the end.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from bus_schemas import messages as msg
from bus_schemas.vocabulary import MAX_TURN_RATE_RAD, NO_LOGIC, SITL
from world import conflicts, metrics, streams
from world.delays import DELAY_PRESETS, LOGNORMAL_MEAN, draw_delay, quantize_delay
from world.scenario import Scenario, to_toml_dict
from world.sensor_noise import NoSensorErrors, SensorErrorModel

MAX_TURN_RATE_RAD_S = MAX_TURN_RATE_RAD  # each aircraft's turn-rate limit, 2 deg/s (paper §IV)
ON_PLAN, WINGS_LEVEL = "its last plan", "wings level"  # how an aircraft without a command flies (fallback_command)
LIMIT_TOL = 1e-9  # relative slack before a command counts as beyond the limit (float round-off)


def nominal_delay(spec) -> float:
    """The delay an agent assumes: the fixed delay, or the mean for a lognormal one (paper §III-B)."""
    d = DELAY_PRESETS.get(spec, spec) if isinstance(spec, str) else spec
    return LOGNORMAL_MEAN if isinstance(d, str) else float(d)


def planned_trajectory(x0: float, y0: float, speed: float, route: list[tuple[float, float, float]],
                       n_steps: int, dt: float) -> np.ndarray:
    """Planned horizontal positions (n+1, 2): the polyline through the route at constant speed,
    continued straight along the last waypoint's heading. (For the paper grid this is exact.)"""
    pts = [(x0, y0)] + [(w[0], w[1]) for w in route]
    seg = np.diff(np.array(pts), axis=0)
    seglen = np.hypot(seg[:, 0], seg[:, 1])
    cum = np.concatenate([[0.0], np.cumsum(seglen)])
    s = np.arange(n_steps + 1) * dt * speed
    out = np.empty((n_steps + 1, 2))
    last = route[-1]
    for k, sk in enumerate(s):
        if sk >= cum[-1]:
            extra = sk - cum[-1]
            out[k] = (last[0] + extra * math.cos(last[2]), last[1] + extra * math.sin(last[2]))
        else:
            i = int(np.searchsorted(cum, sk, side="right") - 1)
            f = (sk - cum[i]) / seglen[i] if seglen[i] > 0 else 0.0
            out[k] = np.array(pts[i]) + f * seg[i]
    return out


class ExternalDynamics(Protocol):
    """An aircraft whose flight the world does not integrate (``dynamics = "sitl"``): each step it
    is given the turn rate the delay line releases and returns where it then truly is."""

    def advance(self, turn_rate: float, dt: float) -> tuple[float, float, float, float, float]:
        """Fly ``turn_rate`` (rad/s, ENU) for ``dt`` s; return x, y, z (m), course sigma (rad), speed (m/s)."""
        ...


@dataclass
class AircraftTruth:
    ac_id: int
    x: float
    y: float
    z: float
    sigma: float
    speed: float
    delay_s: float
    delay_steps: int
    line: deque = field(default_factory=deque)  # commands issued, not yet acting
    last_issued: float = 0.0
    in_effect: float = 0.0
    max_turn_rate: float = MAX_TURN_RATE_RAD_S
    clipped: int = 0  # commands beyond the turn-rate limit, applied clipped
    refused: int = 0  # commands non-finite or beyond the wire limit: replaced as a missing one
    plan: tuple[float, np.ndarray] | None = None  # its agent's last published plan: (t0, positions (n, 2))
    held: int = 0  # ticks without a command flown on its last plan
    levelled: int = 0  # ticks without a command flown wings level (no plan, or past its end)


@dataclass
class RunResult:
    """Everything a run produced; ``to_dict`` is what goes into the result files."""

    scenario: dict
    seed: int
    delays_s: dict[int, float]
    times: np.ndarray
    states: dict[int, np.ndarray]  # (T+1, 4): x, y, z, sigma
    planned: dict[int, np.ndarray]  # (T+1, 3)
    issued: dict[int, np.ndarray]  # (T,) command issued at t
    applied: dict[int, np.ndarray]  # (T,) command in effect over [t, t+1)
    metrics: metrics.RunMetrics
    solve_times: dict[int, list[float]]
    events: list[dict]
    streams: dict = field(default_factory=dict)  # what the random draws came from (world.streams.describe)
    commands_clipped: dict[int, int] = field(default_factory=dict)
    commands_refused: dict[int, int] = field(default_factory=dict)
    external: tuple[int, ...] = ()  # aircraft flown by an external simulator
    without_command: dict[int, dict] = field(default_factory=dict)  # per aircraft: ticks flown on its last plan / level
    # per aircraft the samples it flew, first and last (inclusive): [0, T] unless it entered later
    # or left the airspace (traffic); an aircraft that had not entered when the run ended is absent
    flights: dict[int, tuple[int, int]] = field(default_factory=dict)
    # a traffic run's (an airspace, or aircraft entering later) density metrics (world.conflicts)
    traffic: dict | None = None

    def turn_rate_tracking(self) -> dict[int, dict]:
        """Per externally flown aircraft: how its true course rate followed the turn rate in effect
        (deg/s): RMS and max of the difference, over the steps."""
        out = {}
        for i in self.external:
            err = np.degrees(np.diff(self.states[i][:, 3]) / self._dt - self.applied[i])
            out[i] = {"rms_deg_s": float(np.sqrt(np.mean(err ** 2))) if err.size else 0.0,
                      "max_deg_s": float(np.max(np.abs(err))) if err.size else 0.0}
        return out

    @property
    def degraded(self) -> list[str]:
        """Why the run is not a clean run of its logics (empty if it is): the world had to clip or
        refuse commands, an agent flew a fallback plan, or an agent's command did not come."""
        out = []
        if any(self.commands_clipped.values()):
            out.append("commands_clipped")
        if any(self.commands_refused.values()):
            out.append("commands_refused")
        if any(e["kind"] == "solver_fallback" for e in self.events):
            out.append("solver_fallback")
        if any(e["kind"] == "command_missed" for e in self.events):
            out.append("commands_missed")  # an agent did not decide in time: its last plan was flown
        if any(e["kind"] == "config_conflict" for e in self.events):
            out.append("config_conflict")  # another process sent an agent a config (possible without --secure)
        if any(e["kind"] == "decision_failed" for e in self.events):
            out.append("decisions_failed")  # an agent's logic raised: its last plan was flown
        return out

    def trajectory(self) -> dict:
        """Every step, per aircraft, in SI units: the true state, the planned position, and the
        command issued at t and the one in effect over [t, t + dt) (one fewer than the states)."""
        return {"t_s": self.times.tolist(), "aircraft": {str(i): {
            "x_m": st[:, 0].tolist(), "y_m": st[:, 1].tolist(), "z_m": st[:, 2].tolist(),
            "sigma_rad": st[:, 3].tolist(),
            "planned_x_m": self.planned[i][:, 0].tolist(), "planned_y_m": self.planned[i][:, 1].tolist(),
            "issued_rad_s": self.issued[i].tolist(), "applied_rad_s": self.applied[i].tolist()}
            for i, st in self.states.items()}}

    @property
    def _dt(self) -> float:
        return float(self.times[1] - self.times[0]) if len(self.times) > 1 else 1.0

    def summary(self) -> dict:
        return {"scenario": self.scenario["name"], "seed": self.seed, "streams": self.streams,
                "status": "degraded" if self.degraded else "ok", "degraded": self.degraded,
                "delays_s": {str(k): v for k, v in self.delays_s.items()},
                **self.metrics.to_dict(),
                "solve_time_s": {str(k): _stats(v) for k, v in self.solve_times.items()},
                "solver_fallbacks": sum(1 for e in self.events if e["kind"] == "solver_fallback"),
                "commands_missed": sum(1 for e in self.events if e["kind"] == "command_missed"),
                "commands_clipped": {str(k): v for k, v in self.commands_clipped.items()},
                "commands_refused": {str(k): v for k, v in self.commands_refused.items()},
                "without_command": {str(k): v for k, v in self.without_command.items() if any(v.values())},
                **({"turn_rate_tracking": {str(k): v for k, v in self.turn_rate_tracking().items()}}
                   if self.external else {}),
                **({"flights": {str(k): {"enter_t": v[0] * self._dt, "exit_t": v[1] * self._dt}
                                for k, v in self.flights.items()}, "traffic": self.traffic}
                   if self.traffic is not None else {}),
                "events": self.events}


def _stats(v: list[float]) -> dict:
    if not v:
        return {"n": 0}
    a = np.asarray(v)
    return {"n": int(a.size), "median": float(np.median(a)), "p95": float(np.percentile(a, 95)),
            "max": float(a.max()), "total": float(a.sum())}


class World:
    """The simulator for one scenario. Step it with the commands issued at the current tick."""

    def __init__(self, scenario: Scenario, run_id: str = "run", external: dict[int, ExternalDynamics] | None = None):
        """``external``: the simulators of the aircraft with ``dynamics = "sitl"`` (one each, given
        by the composition root); a scenario that needs one and lacks it is refused."""
        self.scenario = scenario
        self.external = dict(external or {})
        self.plan_source = None  # see note_plan
        wanted = sorted(a.id for a in scenario.aircraft if a.dynamics == "sitl")
        if sorted(self.external) != wanted:
            raise ValueError(f"aircraft {wanted} fly external dynamics but simulators were given for "
                             f"{sorted(self.external)}")
        self.run_id = run_id
        self.epoch = 0  # which start of a distributed world this is (world.session draws it); 0 in-process
        self.dt = scenario.dt_s
        self.n_steps = scenario.n_steps
        self.k = 0
        enc = streams.encounter_key(scenario.name)
        self.streams = streams.describe(scenario.seed, scenario.name)
        self.ac: dict[int, AircraftTruth] = {}
        for spec in scenario.aircraft:
            # one draw per aircraft per run, from that aircraft's own delay stream
            d = draw_delay(streams.stream(scenario.seed, enc, streams.DELAY, spec.id), scenario.aircraft_delay(spec))
            steps = quantize_delay(d, self.dt)
            self.ac[spec.id] = AircraftTruth(spec.id, spec.x_m, spec.y_m, spec.z, spec.sigma, spec.speed, d,
                                             steps, deque([0.0] * steps))
        ids = sorted(self.ac)
        self._daa = {a.id: scenario.aircraft_logic(a) != NO_LOGIC for a in scenario.aircraft}
        pairs = [(i, j) for i in ids for j in ids if i != j]
        self.noise = (SensorErrorModel(scenario.seed, pairs, encounter=enc) if scenario.sensor_errors
                      else NoSensorErrors(None, pairs))
        T = self.n_steps
        self._states = {i: np.zeros((T + 1, 4)) for i in ids}
        self._issued = {i: np.zeros(T) for i in ids}
        self._applied = {i: np.zeros(T) for i in ids}
        self._speeds = {i: np.full(T + 1, self.ac[i].speed) for i in ids}
        self.solve_times: dict[int, list[float]] = {i: [] for i in ids}
        self.events: list[dict] = []
        self._truth: tuple[int, list] = (-1, [])  # _truth_now's cache, by tick
        # traffic: the tick each aircraft enters at, and the one it left the airspace at
        self.enter_k = {a.id: int(round(a.enter_s / self.dt)) for a in scenario.aircraft}
        self._ids = ids  # by id, once
        self.exit_k: dict[int, int] = {}
        self._been_inside: set[int] = set()
        self.flying: list[int] = []  # the aircraft in the run at this tick, by id: flown, observed, told
        self._update_flights()
        self._record()

    @property
    def t(self) -> float:
        return self.k * self.dt

    def _update_flights(self) -> None:
        """Which aircraft are in the run at tick k: those that have entered (``enter_s``) and not
        left the airspace. With an airspace, one that has been inside it leaves at the first
        sample it is outside; its last sample is that one (``RunResult.flights``)."""
        k, air, out = self.k, self.scenario.airspace, []
        for i in self._ids:
            if i in self.exit_k or self.enter_k[i] > k:
                continue
            if air is not None:
                a = self.ac[i]
                if math.hypot(a.x - air.x_m, a.y - air.y_m) <= air.radius_m:
                    self._been_inside.add(i)
                elif i in self._been_inside:
                    self.exit_k[i] = k
                    continue
            out.append(i)
        self.flying = out

    @property
    def done(self) -> bool:
        return self.k >= self.n_steps

    # -- what the agents are told ---------------------------------------------------------------
    def agent_config(self, ac_id: int) -> msg.AgentConfig:
        spec = next(a for a in self.scenario.aircraft if a.id == ac_id)
        s = self.scenario
        route = [msg.Waypoint(w.x_m, w.y_m, w.sigma) for w in spec.route]
        return msg.AgentConfig(
            run=self.run_id, ac_id=ac_id, speed=spec.speed, z=spec.z,
            initial=msg.Waypoint(spec.x_m, spec.y_m, spec.sigma), route=route, equipped=spec.equipped,
            logic=s.aircraft_logic(spec), policy=s.policy, nominal_delay_s=nominal_delay(s.aircraft_delay(spec)),
            max_turn_rate=self.ac[ac_id].max_turn_rate, settings=s.aircraft_settings(spec), epoch=self.epoch,
            origin=self._origin(spec),
        )

    def _origin(self, spec) -> msg.GeoOrigin | None:
        """The frame's origin, for an aircraft flown by an autopilot (its logic may model it)."""
        o = self.scenario.origin
        return msg.GeoOrigin(o.lat_deg, o.lon_deg, o.alt_m) if spec.dynamics == SITL else None

    def has_daa(self, ac_id: int) -> bool:
        """Whether the aircraft has a DAA logic (not "none"): it is told observations, and it may
        publish a plan, which it flies if its commands stop."""
        return self._daa[ac_id]

    def own_state(self, ac_id: int) -> msg.AircraftState:
        a = self.ac[ac_id]
        return msg.AircraftState(self.run_id, ac_id, self.t, a.x, a.y, a.z, a.sigma, a.speed, a.in_effect)

    def observations(self, observer: int) -> list[msg.Observation]:
        """What ``observer`` sees of every other aircraft within the scenario's surveillance range
        (sensor errors applied)."""
        run, t, out = self.run_id, self.t, []
        noise = None if isinstance(self.noise, NoSensorErrors) else self.noise  # zeros: nothing to add
        rng = self.scenario.surveillance_range_m
        me = self.ac[observer]
        for j, x, y, z, vx, vy in self._truth_now():
            if j == observer:
                continue
            if noise is not None:
                # drawn whether or not j is in range: each pair's error stream is the same either way
                dp, dv = noise.errors(observer, j)
            if rng is not None and math.hypot(x - me.x, y - me.y) > rng:
                continue
            if noise is not None:
                x, y, vx, vy = x + float(dp[0]), y + float(dp[1]), vx + float(dv[0]), vy + float(dv[1])
            out.append(msg.Observation(run, observer, j, t, x, y, z, vx, vy))
        return out

    def _truth_now(self) -> list[tuple[int, float, float, float, float, float]]:
        """(id, x, y, z, vx, vy) of every aircraft at this tick, by id: computed once per tick, not
        once per observer (N percepts a tick would otherwise take N² cosines)."""
        if self._truth[0] != self.k:
            rows = []
            for j in self.flying:
                b = self.ac[j]
                rows.append((j, float(b.x), float(b.y), float(b.z), b.speed * math.cos(b.sigma),
                             b.speed * math.sin(b.sigma)))
            self._truth = (self.k, rows)
        return self._truth[1]

    def note_plan(self, ac_id: int, plan: msg.Plan | None) -> None:
        """The agent's newest published plan (from its intent): what the aircraft flies if its
        commands stop (``fallback_command``). ``plan_source``, if set, is asked first: a callable
        ``(ac_id) -> None`` that calls ``note_plan`` with an intent it kept undecoded (the bus node
        decodes an intent only when a fallback needs it, not every tick)."""
        a = self.ac.get(ac_id)
        if a is None or plan is None or plan.dt != self.dt or len(plan.xy) < 3:
            return
        a.plan = (float(plan.t0), np.asarray(plan.xy, dtype=float))

    def fallback_command(self, ac_id: int) -> tuple[float, str]:
        """The command issued for an aircraft whose agent sent none this tick, and how it was chosen.

        Policy: fly the last published plan, then wings level. The command issued at t acts at
        t + delay, so it is the turn rate the plan implies over [t + delay, t + delay + dt): the
        change of its segment heading there (the world's Euler unicycle: segment k points along
        sigma_k, and sigma_{k+1} = sigma_k + dt u_k). Without a plan, or past its end: 0 (wings
        level), not the last turn rate, which would circle the aircraft for as long as its agent
        is gone."""
        if self.plan_source is not None:
            self.plan_source(ac_id)
        a = self.ac[ac_id]
        if a.plan is not None:
            t0, xy = a.plan
            k = int(round((self.t + a.delay_steps * self.dt - t0) / self.dt))
            if 0 <= k and k + 2 < len(xy):
                d0, d1 = xy[k + 1] - xy[k], xy[k + 2] - xy[k + 1]
                u = math.remainder(math.atan2(d1[1], d1[0]) - math.atan2(d0[1], d0[0]), 2 * math.pi) / self.dt
                return max(-a.max_turn_rate, min(a.max_turn_rate, u)), f"{ON_PLAN} (of t={t0:g})"
        return 0.0, f"{WINGS_LEVEL} (no plan left)"

    def percept(self, ac_id: int, session: str = "") -> msg.Percept:
        """Everything ``ac_id`` is told at this tick: its own state and its observations. An aircraft
        without a DAA logic (logic "none": unequipped, or flying its route blind) has no surveillance
        and is told no observations: with 10 such aircraft a tick's percepts are 90 observations
        shorter. Every observer-target pair has its own error stream (``SensorErrorModel``), so the
        others' observations are the same draws either way."""
        seen = self.observations(ac_id) if self._daa[ac_id] else []
        return msg.Percept(self.run_id, ac_id, self.t, self.own_state(ac_id), seen, self.epoch, session)

    # -- advancing the truth --------------------------------------------------------------------
    def step(self, commands: dict[int, float], solve_times: dict[int, float] | None = None) -> None:
        """Issue the commands of tick t, apply what the delay lines release, advance to t+dt.

        An aircraft with no command this tick flies its agent's last plan, then wings level
        (``fallback_command``). A non-finite command, or one beyond the wire limit, is refused and
        replaced the same way (counted, and recorded as an event), never applied. A command beyond the aircraft's turn-rate limit is applied clipped to it,
        counted, and recorded as an event when clipping starts: the aircraft cannot turn faster.
        """
        for i in self.flying:
            a = self.ac[i]
            c = commands.get(i)
            if c is None or not math.isfinite(c) or abs(c) > msg.MAX_TURN_RATE:
                u, how = self.fallback_command(i)
                if c is not None:
                    a.refused += 1
                    self.event("command_refused", i, f"refused command {c!r}; flying {how}")
                a.held += how.startswith(ON_PLAN)
                a.levelled += how.startswith(WINGS_LEVEL)
                c = u
            elif abs(c) > a.max_turn_rate * (1.0 + LIMIT_TOL):
                if a.clipped == 0 or abs(a.last_issued) < a.max_turn_rate * (1.0 - LIMIT_TOL):
                    self.event("command_clipped", i, f"command {math.degrees(c):.3f} deg/s beyond the "
                               f"{math.degrees(a.max_turn_rate):.3f} deg/s limit; applied clipped")
                a.clipped += 1
                c = math.copysign(a.max_turn_rate, c)
            a.last_issued = float(c)
            a.line.append(float(c))
            a.in_effect = a.line.popleft()
            self._issued[i][self.k] = a.last_issued
            self._applied[i][self.k] = a.in_effect
            if solve_times and i in solve_times:
                self.solve_times[i].append(solve_times[i])
        for i in self.flying:
            a = self.ac[i]
            ext = self.external.get(i)
            if ext is None:  # paper §II-A: Euler step of the unicycle, t_e = dt
                a.x += self.dt * a.speed * math.cos(a.sigma)
                a.y += self.dt * a.speed * math.sin(a.sigma)
                a.sigma += self.dt * a.in_effect
                continue
            x, y, z, sigma, speed = ext.advance(a.in_effect, self.dt)
            if not all(math.isfinite(v) for v in (x, y, z, sigma, speed)):
                raise RuntimeError(f"aircraft {i}: its simulator returned a non-finite state at t={self.t:g}")
            # the course unwrapped next to the last one, as the unicycle's heading accumulates
            a.x, a.y, a.z, a.speed = x, y, z, speed
            a.sigma += math.remainder(sigma - a.sigma, 2.0 * math.pi)
        self.k += 1
        self._update_flights()
        self._record()

    def _record(self) -> None:
        for i, a in self.ac.items():
            self._states[i][self.k] = (a.x, a.y, a.z, a.sigma)
            self._speeds[i][self.k] = a.speed

    def event(self, kind: str, ac_id: int | None, detail: str) -> None:
        self.events.append({"t": self.t, "kind": kind, "ac_id": ac_id, "detail": detail})

    # -- scoring --------------------------------------------------------------------------------
    def result(self) -> RunResult:
        T = self.k
        times = np.arange(T + 1) * self.dt
        pos, vel, plan, flights = {}, {}, {}, {}
        for spec in self.scenario.aircraft:
            i = spec.id
            st = self._states[i][: T + 1]
            pos[i] = st[:, :3]
            v = self._speeds[i][: T + 1] if i in self.external else spec.speed  # kinematic: as it always was
            vel[i] = np.stack([v * np.cos(st[:, 3]), v * np.sin(st[:, 3]), np.zeros(T + 1)], 1)
            route = [(w.x_m, w.y_m, w.sigma) for w in spec.route]
            k0 = min(self.enter_k[i], T)  # the route is flown from the aircraft's entry; held before it
            pl = planned_trajectory(spec.x_m, spec.y_m, spec.speed, route, T - k0, self.dt)
            pl = np.concatenate([np.repeat(pl[:1], k0, axis=0), pl])
            plan[i] = np.column_stack([pl, np.full(T + 1, spec.z)])
            if self.enter_k[i] <= T:
                flights[i] = (self.enter_k[i], min(self.exit_k.get(i, T), T))
        m = metrics.score_run(pos, vel, plan, spans=flights)
        traffic = None
        if self.scenario.airspace is not None or any(self.enter_k.values()):
            traffic = conflicts.traffic_metrics(pos, vel, flights, self.dt)
        return RunResult(
            scenario=to_toml_dict(self.scenario), seed=self.scenario.seed,
            delays_s={i: a.delay_s for i, a in self.ac.items()}, times=times,
            states={i: s[: T + 1].copy() for i, s in self._states.items()}, planned=plan,
            issued={i: v[:T].copy() for i, v in self._issued.items()},
            applied={i: v[:T].copy() for i, v in self._applied.items()},
            metrics=m, solve_times=self.solve_times, events=self.events, streams=self.streams,
            commands_clipped={i: a.clipped for i, a in self.ac.items()},
            commands_refused={i: a.refused for i, a in self.ac.items()},
            external=tuple(sorted(self.external)),
            without_command={i: {"last_plan": a.held, "wings_level": a.levelled} for i, a in self.ac.items()},
            flights=flights, traffic=traffic,
        )
