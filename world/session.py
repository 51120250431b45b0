"""The world's side of a distributed run: one run hosted on a bus for agents in other processes (or
on other hosts), over Zenoh. The command line is ``world.main`` (`daa-world`); this module is what
it runs, and what tests and benchmarks drive directly.

World side only: this module never imports ``agent``. The agents are ``daa-agent --id N`` processes
(``agent.main``); both talk through ``bus_schemas.zenoh_bus.ZenohBus`` with the same keys and bytes
as an in-process run (``daa.runner.run_inprocess``).

Topology. The world is the Zenoh router (``--listen tcp/0.0.0.0:7447``); every agent is a client
connected to it, so each agent has exactly one link, to the world.

Liveliness and config delivery. Each agent declares the token ``daa/{run}/ac/{id}/alive`` after
its subscriptions (one link, so the router registers them first). The world watches
``daa/{run}/ac/*/alive`` with history. When a token appears the world records ``agent_joined`` and
publishes that aircraft's ``AgentConfig`` -- every time, so a restarted agent gets its config again
and rejoins. The agent builds its logic and answers with an ``Event(kind="agent_joined",
detail="configured")`` on ``daa/{run}/events``: from then on the aircraft is *ready* and the world
awaits its commands. When a token goes (the agent exited, was killed, or its link's 1 s lease
expired) the world records ``agent_left`` at once and stops waiting for it; its aircraft flies its
agent's last published plan, then wings level, as for any missing command (``World.fallback_command``). The world declares ``daa/{run}/world/alive``; agents
exit when it goes.

Start. The world waits (``--join-timeout``) until every aircraft's agent is ready, publishes
``RunControl(kind="start")`` and tick 0. At the end it writes the results, then publishes
``RunControl(kind="stop")``; on SIGINT/SIGTERM it writes partial results and publishes ``abort``.

Clocks.

* ``lockstep`` (deterministic). Tick t: the world publishes, per aircraft in id order, the
  aircraft's ``Percept`` (its state and its observations, one message; ``WorldNode.tick``); then it waits until every agent that was
  ready when tick t was published and is still alive has sent its command for t, at most
  ``--deadline`` seconds (after each ``RESEND_AFTER_S`` without one it publishes the percept again
  to the agents still awaited, which answer a tick they have decided with the same intent and
  command: a message lost in flight costs a second, not the deadline); then it advances. A command
  that has not arrived is missing: the aircraft flies its last plan (then wings level) and
  ``command_missed`` is recorded. Late commands (for an earlier
  tick) are dropped and counted. The agents' side of determinism (using exactly the neighbours'
  intents of t-1 at tick t) is in ``agent.main``; the agent publishes its intent before its command,
  so the world, by awaiting the commands, has waited for the intents too.
* ``realtime`` (``--speed-factor X``). Tick k is published at wall time k·dt/X from the start; the
  world advances at (k+1)·dt/X with the newest command each aircraft has sent since the last step
  (for any tick up to now); agents decide asynchronously and do not wait for intents. An aircraft
  with no new command flies its last plan, then wings level (``command_missed``).

The result file (``--out``) is what ``daa run --out`` writes (``RunResult.summary()`` with the
events, plus ``settings``), plus a ``distributed`` section: clock, agents, timings, late and missed
commands, decode statistics and a SHA-256 of the true trajectories (for bit-for-bit comparisons).
"""
from __future__ import annotations

import dataclasses
import hashlib
import logging
import math
import secrets
import threading
import time
from pathlib import Path

import numpy as np

from bus_schemas import codec, keys
from bus_schemas import messages as msg
from bus_schemas.security import mavlink_key_name, read_mavlink_key
from bus_schemas.vocabulary import CLOCKS
from bus_schemas.zenoh_bus import ZenohBus  # noqa: F401  (the bus a DistributedWorld is given)
from world.engine import RunResult, World
from world.node import FALLBACK_PREFIX, WorldNode
from world.provenance import provenance
from world.scenario import Scenario

log = logging.getLogger("daa.world")


class Interrupted(Exception):
    """SIGINT / SIGTERM during a run."""


def trajectory_digest(res: RunResult) -> str:
    """SHA-256 over the true states and the issued / applied commands of every aircraft."""
    h = hashlib.sha256()
    for i in sorted(res.states):
        for arr in (res.states[i], res.issued[i], res.applied[i]):
            h.update(np.ascontiguousarray(arr, dtype="<f8").tobytes())
    return h.hexdigest()


# s an aircraft handed out at join stays reserved for its session while that agent's token has not
# appeared (ours: an agent configures itself in well under this; then its token holds the aircraft)
CLAIM_HOLD_S = 15.0
# s the lock-step clock waits for an agent of the run that is gone before flying on without it: the
# agents' own rejoin window (agent.session.DEFAULT_REJOIN_TIMEOUT_S), so a partition the agents survive
# the clock survives too (ours)
DEFAULT_REJOIN_WAIT_S = 60.0
STOP_REPEAT_S = 5.0  # s the final stop is repeated for, until every live agent has acknowledged it (ours)
STOP_EVERY_S = 0.25  # s between repeats
# s a lock-step tick waits for a command before it publishes the percept again to the agents still
# awaited (ours; SessionWorldNode.resend): well above a tick's decision time here (ms), far below
# the deadline
RESEND_AFTER_S = 1.0
# s an agent that reported it is building its logic may take beyond the join timeout (ours: a first MPC
# build on a cold cache took 39 s, three on two cores about 2.5 min; a logic that takes longer is broken)
BUILD_TIMEOUT_S = 600.0
SITL_BASE_PORT = 14550  # aircraft N's hosted autopilot listens on udp 14550 + N by default (MAVLink's GCS port)


def _process_sitl(bus, run_id: str, sc: Scenario) -> dict:
    """A handle on a ``daa-sitl --world`` process per ``dynamics = "sitl"`` aircraft (world/sitl/remote.py)."""
    if not any(a.dynamics == "sitl" for a in sc.aircraft):
        return {}
    from world.sitl.remote import RemoteSitl
    from world.sitl.vehicle import DEFAULT_MODEL

    return {a.id: RemoteSitl(bus, run_id, a, sc.origin, DEFAULT_MODEL) for a in sc.aircraft if a.dynamics == "sitl"}


def _hosted_sitl(sc: Scenario, urls: dict[int, str], keys_dir: Path | None = None) -> dict:
    """A hosted SITL aircraft per ``dynamics = "sitl"`` aircraft (their delays are set once the
    World has drawn them). ``keys_dir`` (``--secure``): each autopilot signs its MAVLink link with
    the folder's ``mavlink-N.key``, which its agent must use too."""
    if not any(a.dynamics == "sitl" for a in sc.aircraft):
        return {}
    from world.sitl.hosted import HostedSitl

    out = {}
    try:
        for a in sc.aircraft:
            if a.dynamics == "sitl":
                key = None if keys_dir is None else read_mavlink_key(keys_dir / mavlink_key_name(a.id))
                out[a.id] = HostedSitl(a, sc.origin, urls.get(a.id, f"udpin:127.0.0.1:{SITL_BASE_PORT + a.id}"),
                                       signing_key=key)
    except Exception:
        for sim in out.values():
            sim.close()
        raise
    return out


class SessionWorldNode(WorldNode):
    """WorldNode whose command handler runs on Zenoh's threads: guarded by a lock, wakes waiters."""

    def __init__(self, bus, world: World, cond: threading.Condition, realtime: bool, sims: dict):
        self.cond, self.realtime, self.sims = cond, realtime, sims  # sims: the world's hosted SITL aircraft
        self.late = 0
        self.sent: dict[int, bytes] = {}  # this tick's percepts, by aircraft: published again if overdue
        self.resent = 0
        self.awaited: set[int] = set()
        super().__init__(bus, world)

    def _on_cmd(self, key: str, payload: bytes) -> None:
        with self.cond:
            if not self.realtime:
                n = self.stats["Command.t: not for this tick"]
                super()._on_cmd(key, payload)
                if self.stats["Command.t: not for this tick"] > n:
                    self.late += 1
            else:  # newest command since the last step, issued at any tick up to now
                c = self.authentic_command(key, payload, lambda t: t <= self.world.t)
                if c is None:
                    return
                old = self.commands.get(c.ac_id)
                if old is None or c.t >= old.t:
                    if c.t < self.world.t:
                        self.late += 1
                    self.commands[c.ac_id] = c
                if self.on_command is not None:
                    self.on_command(c)
            self.cond.notify_all()

    def _on_intent(self, key: str, payload: bytes) -> None:
        with self.cond:  # the plan is read by advance() on the main thread
            super()._on_intent(key, payload)

    def tick(self) -> None:
        with self.cond:
            self.commands = {}
        w = self.world
        with self.cond:
            owners = dict(self.owner)
        self.sent = {}
        for i in w.flying:  # as WorldNode.tick, outside the lock (commands may arrive meanwhile)
            data = self.sent[i] = codec.encode(w.percept(i, owners.get(i, "")))
            self.bus.publish(self.percept_keys[i], data)

    def resend(self, aircraft) -> None:
        """This tick's percept once more to ``aircraft`` (lock-step, a command overdue): Zenoh can
        lose a message in flight when another session's link dies (seen: a route follower's command
        gone as a neighbour was killed), and the agent answers a percept it has decided already with
        the same intent and command again (agent.session), so the tick goes on without waiting out
        the deadline. Outside the lock, as ``tick``."""
        for i in sorted(aircraft):
            data = self.sent.get(i)
            if data is not None:
                self.resent += 1
                self.bus.publish(self.percept_keys[i], data)

    def advance(self, live: set[int]) -> int:
        """Step the world with the commands received; return how many live agents missed."""
        with self.cond:
            w = self.world
            cmds = dict(self.commands)
            self.commands = {}
            missed = 0
            for i in w.flying:
                if i not in cmds:
                    if i in live:
                        missed += 1
                    w.event("command_missed", i, f"no command for t={w.t:.1f}; flying {w.fallback_command(i)[1]}"
                            + ("" if i in live else " (no agent)"))
                elif cmds[i].status.startswith(FALLBACK_PREFIX):
                    w.event("solver_fallback", i, cmds[i].status)
            cmds = self.decided(cmds)
            for i, sim in self.sims.items():  # a tick its agent commanded: its guidance must be in
                if i in cmds and not cmds[i].status.startswith(msg.AUTOPILOT_LOST):
                    sim.expected += 1
            w.step({i: c.turn_rate for i, c in cmds.items()}, {i: c.solve_time_s for i, c in cmds.items()})
            return missed


class DistributedWorld:
    """One run hosted on a bus with liveliness (``ZenohBus``); see the module docstring."""

    def __init__(self, bus: ZenohBus, scenario: Scenario, run_id: str = "dist", *, clock: str = "lockstep",
                 deadline_s: float = 10.0, speed_factor: float = 1.0, progress_every_s: float = 0.0,
                 sitl_mavlink: dict[int, str] | None = None, mavlink_keys: Path | None = None,
                 sitl_processes: bool = False, authenticated: bool = False,
                 rejoin_wait_s: float = DEFAULT_REJOIN_WAIT_S):
        """``sitl_mavlink``: the MAVLink address each ``dynamics = "sitl"`` aircraft's autopilot listens
        on (default ``udpin:127.0.0.1:{SITL_BASE_PORT + id}``); its agent flies it with ``--autopilot``.
        ``sitl_processes``: those aircraft are flown by ``daa-sitl --world`` processes instead, which
        join like agents (world/sitl/remote.py); their MAVLink address is theirs."""
        if clock not in CLOCKS:
            raise ValueError(f"clock must be one of {CLOCKS}, got {clock!r}")
        if not (deadline_s > 0 and math.isfinite(deadline_s)):
            raise ValueError("deadline must be a positive number of seconds")
        if not (speed_factor > 0 and math.isfinite(speed_factor)):
            raise ValueError("speed factor must be positive")
        self.bus, self.run_id, self.clock = bus, run_id, clock
        self.authenticated = bool(authenticated)  # --secure: mTLS and access control prove who sent what
        if not (rejoin_wait_s >= 0 and math.isfinite(rejoin_wait_s)):
            raise ValueError("--rejoin-wait must be a finite number of seconds >= 0")
        self.rejoin_wait_s = float(rejoin_wait_s)  # lock-step: the clock's pause for an agent that is gone
        self.paused: list[dict] = []  # the pauses: t, wall seconds, aircraft waited for, those not back
        self.ready_after_s: float | None = None  # wall s from waiting for the agents to all of them ready
        self.given_up: set[int] = set()  # agents waited for in vain: the clock no longer pauses for them
        self.deadline_s, self.speed_factor = float(deadline_s), float(speed_factor)
        if sitl_processes and sitl_mavlink:
            raise ValueError("SITL processes own their MAVLink endpoints (daa-sitl --mavlink): --sitl-mavlink "
                             "goes with the hosted SITL only")
        self.sims = _process_sitl(bus, run_id, scenario) if sitl_processes else \
            _hosted_sitl(scenario, sitl_mavlink or {}, mavlink_keys)
        if self.sims and clock != "lockstep":
            for sim in self.sims.values():
                sim.close()
            raise ValueError("aircraft on dynamics 'sitl' fly in lock-step only (the world steps their JSBSim)")
        self.world = World(scenario, run_id, self.sims)
        # this start of the world: configs, percepts and the stop carry it, so an agent of an earlier
        # start (a world restarted within its rejoin window) starts afresh instead of mixing the runs
        self.world.epoch = secrets.randbelow(msg.EPOCH_MAX) + 1
        for i, sim in self.sims.items():  # the delay the world drew, in its steps, as for the unicycle
            sim.delay_s = self.world.ac[i].delay_steps * self.world.dt
        self.sitl_processes = bool(sitl_processes)
        self._config_deferred: set[int] = set()  # agents waiting for their aircraft's daa-sitl to be ready
        self.cond = threading.Condition()
        self.alive: set[int] = set()
        self.ready: set[int] = set()
        self.agent_logics: dict[int, str] = {}  # the logic each agent said it flies (daa-agent --logic: its own)
        self.building: dict[int, float] = {}  # aircraft whose agent builds its logic -> since (monotonic s)
        self.stopped: set[int] = set()  # aircraft whose agent acknowledged the final stop
        self.joins: dict[int, int] = {i: 0 for i in self.world.ac}
        self.stats = codec.DecodeStats()
        self.node = SessionWorldNode(bus, self.world, self.cond, realtime=(clock == "realtime"), sims=self.sims)
        self.tick_wall_s: list[float] = []
        self.on_tick = None  # called with the world after each step (a recorder's log_tick)
        self.missed_live = 0
        self.overruns = 0
        self.status = "created"
        self.progress_every_s = float(progress_every_s)
        self._token = bus.declare_token(keys.world_alive(run_id))
        self._ev_sub = bus.subscribe(keys.agent_events_all(run_id), self._on_event)
        self._live_sub = bus.subscribe_liveliness(keys.alive_all(run_id), self._on_liveliness, history=True)
        self.claims: dict[int, tuple[str, float]] = {}  # aircraft -> (session, monotonic s) handed out at join
        self.claimants: set[str] = set()  # sessions whose claimant token is alive (keys.claimant)
        self._claimant_sub = bus.subscribe_liveliness(keys.claimant_all(run_id), self._on_claimant, history=True)
        self._join_sub = bus.subscribe(keys.join(run_id), self._on_join)
        self._sitl_sub = (bus.subscribe_liveliness(keys.sitl_alive_all(run_id), self._on_sitl_liveliness, history=True)
                          if self.sitl_processes else None)
        for sim in self.sims.values():
            sim.on_ready = self._sitl_ready  # a daa-sitl process's first state (a hosted vehicle is ready at once)

    # -- daa-sitl processes coming and going (Zenoh threads) ---------------------------------------
    def _on_sitl_liveliness(self, key: str, alive: bool) -> None:
        ac = keys.parse_sitl(key)
        if ac is None or ac not in self.sims:
            return
        if alive:
            self.world.event("info", ac, "daa-sitl process joined; SITL config sent")
            log.info("aircraft %d: daa-sitl process joined", ac)
            self.sims[ac].send_config()
        else:
            self.world.event("warning", ac, "daa-sitl process left")
            log.warning("aircraft %d: daa-sitl process left at t=%.1f", ac, self.world.t)

    def _sitl_ready(self, ac: int) -> None:
        """Aircraft ``ac``'s vehicle is up: an agent that joined meanwhile gets its config now."""
        with self.cond:
            send = ac in self._config_deferred and ac in self.alive
            self._config_deferred.discard(ac)
            self.cond.notify_all()
        if send:
            self.bus.publish(keys.config(self.run_id, ac), codec.encode(self.agent_config(ac)))

    # -- ids handed out at join (`daa-agent --id auto`; Zenoh threads) -----------------------------
    def assignable(self) -> list[int]:
        """Aircraft an agent without an id may be given: not flown on a hosted SITL autopilot (its
        agent needs that autopilot's address, so it is started with its id)."""
        return [i for i in sorted(self.world.ac) if i not in self.sims]

    def _on_claimant(self, key: str, alive: bool) -> None:
        """An agent asking for an aircraft came or went: a gone claimant's unused claim is freed."""
        session = keys.parse_claimant(key)
        if session is None:
            return
        with self.cond:
            if alive:
                self.claimants.add(session)
                return
            self.claimants.discard(session)
            for ac in [i for i, (s, _) in self.claims.items() if s == session and i not in self.alive]:
                del self.claims[ac]

    def _on_join(self, key: str, payload: bytes) -> None:
        req = codec.safe_decode(payload, msg.JoinRequest, self.stats, log, key=key)
        if req is None or req.run != self.run_id:
            return
        with self.cond:
            if req.session not in self.claimants:  # no live token of its own: a claim made up, never granted
                self.stats.record("JoinRequest.session: no live claimant token")
                return
        now = time.monotonic()
        with self.cond:
            mine = [i for i, (s, _) in self.claims.items() if s == req.session]
            if mine:  # asked again (the answer was lost, or it is still connecting): the same aircraft
                ac = mine[0]
            else:  # the lowest id with no agent and no recent claim by another session
                free = [i for i in self.assignable() if i not in self.alive and
                        (i not in self.claims or now - self.claims[i][1] > CLAIM_HOLD_S)]
                ac = free[0] if free else None
                if ac is not None:
                    self.claims[ac] = (req.session, now)
                    self.world.event("info", ac, f"aircraft {ac} handed out at join to session {req.session}")
                    log.info("aircraft %d: handed out to session %s", ac, req.session)
            detail = "" if ac is not None else (
                f"every aircraft of the run already has an agent ({len(self.assignable())} to hand out)")
        self.bus.publish(keys.assignment(self.run_id, req.session),
                         codec.encode(msg.Assignment(self.run_id, req.session, ac, detail)))

    # -- agents coming and going (Zenoh threads) -------------------------------------------------
    def _on_liveliness(self, key: str, alive: bool) -> None:
        ac = keys.parse_ac(key)
        if ac is None or ac not in self.world.ac:
            return
        with self.cond:
            if alive:
                self.alive.add(ac)
                self.ready.discard(ac)
                self.joins[ac] += 1
                sim = self.sims.get(ac)
                wait = sim is not None and not sim.ready.is_set()
                self.world.event("agent_joined", ac, f"liveliness token; config {'deferred until its daa-sitl is ready' if wait else 'sent'} (join {self.joins[ac]})")
                log.info("aircraft %d: agent joined (join %d) at t=%.1f", ac, self.joins[ac], self.world.t)
                if wait:  # its adapter needs the autopilot's heartbeat to configure
                    self._config_deferred.add(ac)
                else:
                    self.bus.publish(keys.config(self.run_id, ac), codec.encode(self.agent_config(ac)))
            elif ac in self.alive:
                self.alive.discard(ac)
                self.ready.discard(ac)
                self.node.owner.pop(ac, None)  # its agent is gone: the next one to command it keeps it
                self.world.event("agent_left", ac, "liveliness token lost")
                log.warning("aircraft %d: agent left at t=%.1f", ac, self.world.t)
            self.cond.notify_all()

    def agent_config(self, ac: int) -> msg.AgentConfig:
        """The world's config for ``ac``, with the clock the agent must follow and, for an aircraft
        flown on an autopilot, the frame's origin its adapter needs (the agent is told its address)."""
        cfg = self.world.agent_config(ac)
        o = self.world.scenario.origin if ac in self.sims else None
        return dataclasses.replace(cfg, clock=msg.ClockSettings(self.clock, 0.5 * self.deadline_s),
                                   origin=None if o is None else msg.GeoOrigin(o.lat_deg, o.lon_deg, o.alt_m))

    def _on_event(self, key: str, payload: bytes) -> None:
        """An agent's report, on its aircraft's own events key: the aircraft is the key's (what the
        transport's access control proves), and an event that names another is ignored, counted."""
        ev = codec.safe_decode(payload, msg.Event, self.stats, log, key=key)
        if ev is None:
            return
        ac = keys.parse_ac(key)
        if ac is None or ev.ac_id != ac or ac not in self.world.ac:
            self.stats.record("Event.ac_id: not the aircraft of its key")
            return
        if ev.kind == "agent_gave_up":
            with self.cond:  # a second agent that found the aircraft taken
                self.node.refused_sessions.setdefault(ac, set()).add(ev.detail)
                self.world.event("agent_refused", ac, f"a second agent gave up: {ev.detail}"[:200])
            log.warning("aircraft %d: a second agent gave up (%s)", ac, ev.detail)
        elif ev.kind == "agent_building":
            with self.cond:
                if ac in self.alive and ac not in self.ready:
                    self.building.setdefault(ac, time.monotonic())
                    self.cond.notify_all()
        elif ev.kind == "agent_stopped":
            with self.cond:
                self.stopped.add(ac)
                self.cond.notify_all()
        elif ev.kind == "agent_joined":
            self._on_ack(ac, ev.detail)
        elif ev.kind == "config_conflict":  # another process sent this agent a config: only without --secure
            with self.cond:
                self.world.event("config_conflict", ac, ev.detail[:200])
            log.error("aircraft %d: its agent was sent a different config within the run", ac)

    def _on_ack(self, ac: int, detail: str) -> None:
        """An agent's acknowledgement of its config: the aircraft is ready, flown by that session
        alone; an acknowledgement from a second session is refused, and that agent is told."""
        ack = msg.parse_ack(detail)
        if ack is None:
            self.stats.record("Event.detail: not an acknowledgement")
            return
        flies, session = ack
        with self.cond:
            if ac not in self.alive:
                return
            owner = self.node.owner.get(ac)
            if owner is not None and owner != session:
                self.node.refuse(ac, session, owner)
                return
            self.node.owner[ac] = session
            self.ready.add(ac)
            self.building.pop(ac, None)
            planned = self.world.agent_config(ac).logic
            if self.agent_logics.get(ac) != flies and flies != planned:
                self.world.event("info", ac, f"its agent flies its own logic {flies} (the scenario's: {planned})"[:200])
            self.agent_logics[ac] = flies
            log.info("aircraft %d: agent configured (logic %s, session %s)", ac, flies, session)
            self.cond.notify_all()

    # -- the run ----------------------------------------------------------------------------------
    def wait_for_agents(self, timeout_s: float, stop: threading.Event | None = None) -> bool:
        """Wait until every aircraft has a ready agent; False on timeout."""
        t0 = time.monotonic()
        t_end = t0 + timeout_s
        want = set(self.world.ac)
        with self.cond:
            while not (want <= self.ready and all(s.ready.is_set() for s in self.sims.values())):
                # an agent building its logic is waited for, up to BUILD_TIMEOUT_S from its report
                building = [t for ac, t in self.building.items() if ac in self.alive and ac not in self.ready]
                left = max([t_end] + [t + BUILD_TIMEOUT_S for t in building]) - time.monotonic()
                if left <= 0 or (stop is not None and stop.is_set()):
                    return False
                self._idle_sims()
                self.cond.wait(min(left, 0.02 if self.sims else 0.2))
        self.ready_after_s = time.monotonic() - t0
        return True

    def _idle_sims(self) -> None:
        """Keep the hosted autopilots answering (handshakes, heartbeats) while the world waits."""
        for sim in self.sims.values():
            sim.idle()

    def missing_agents(self) -> list[int]:
        with self.cond:
            return sorted(set(self.world.ac) - self.ready)

    def missing_sitl(self) -> list[int]:
        """Aircraft whose ``daa-sitl`` process has not reported ready."""
        return sorted(i for i, s in self.sims.items() if not s.ready.is_set())

    def _control(self, kind: str) -> None:
        s = self.world.scenario
        try:
            self.bus.publish(keys.control(self.run_id), codec.encode(
                msg.RunControl(self.run_id, kind, float(s.duration_s), float(s.dt_s), int(s.seed), self.world.epoch)))
        except Exception:  # the bus may already be gone at shutdown
            log.debug("could not publish RunControl %s", kind, exc_info=True)

    def run(self, stop: threading.Event | None = None) -> RunResult:
        """Run to the end (``Interrupted`` if ``stop`` is set meanwhile)."""
        stop = stop or threading.Event()
        w = self.world
        self.status = "running"
        w.event("run_started", None, f"clock={self.clock} deadline={self.deadline_s:g}s "
                f"speed_factor={self.speed_factor:g}")
        self._control("start")
        period = w.dt / self.speed_factor
        t_start = time.monotonic()
        with self.cond:
            flown = set(self.ready)  # the aircraft whose agents start the run
        while not w.done:
            if stop.is_set():
                raise Interrupted()
            k = w.k
            if self.clock == "lockstep" and self.rejoin_wait_s > 0:
                self._pause_for_lost(flown, stop)
            with self.cond:  # the agents of the aircraft in the run at this tick (traffic: entered, not left)
                self.node.awaited = set(self.alive & self.ready) & set(w.flying)
            t0 = time.monotonic()
            if self.clock == "realtime":
                lag = t0 - (t_start + k * period)
                if lag > 0.5 * period:
                    self.overruns += 1
            self.node.tick()
            if self.clock == "lockstep":
                t_dead, t_resend = t0 + self.deadline_s, t0 + RESEND_AFTER_S
                while True:
                    with self.cond:
                        waiting = (self.node.awaited & self.alive) - set(self.node.commands)
                        now = time.monotonic()
                        left = t_dead - now
                        if not waiting or left <= 0 or stop.is_set():
                            break
                        if now < t_resend:
                            self._idle_sims()
                            self.cond.wait(min(left, t_resend - now, 0.005 if self.sims else 0.2))
                            continue
                    t_resend = now + RESEND_AFTER_S
                    self.node.resend(waiting)
                self.tick_wall_s.append(time.monotonic() - t0)
            else:
                while not stop.is_set():
                    left = t_start + (k + 1) * period - time.monotonic()
                    if left <= 0:
                        break
                    stop.wait(min(left, 0.2))
                self.tick_wall_s.append(time.monotonic() - t0)
            if stop.is_set():
                raise Interrupted()
            with self.cond:
                live = set(self.node.awaited & self.alive)
            self.missed_live += self.node.advance(live)
            if self.on_tick is not None:
                self.on_tick(w)
            if self.progress_every_s > 0 and w.k % max(1, round(self.progress_every_s / w.dt)) == 0:
                print(f"daa-world: t={w.t:.0f} s", flush=True)
        w.event("run_finished", None, f"{w.k} steps")
        self.status = "completed"
        return w.result()

    def _pause_for_lost(self, flown: set[int], stop: threading.Event) -> None:
        """Lock-step: an agent of the run that is gone (a partition and a dead agent look the same)
        pauses the clock until it is back, at most ``rejoin_wait_s`` per outage; the pauses are
        recorded (``distributed.paused``). Without it the world would fly the rest of the run, with
        nobody to wait for, in milliseconds. An agent that does not come back in time is flown on
        without (its last plan, then wings level: ``command_missed``)."""
        with self.cond:
            lost = {i for i in flown if i not in self.ready} - self.given_up - set(self.world.exit_k)
            if not lost:
                return
            t0 = time.monotonic()
            t_end = t0 + self.rejoin_wait_s
            log.warning("aircraft %s: agent gone at t=%.1f; the clock waits up to %g s for it", sorted(lost),
                        self.world.t, self.rejoin_wait_s)
            while lost - self.ready and time.monotonic() < t_end and not stop.is_set():
                self._idle_sims()
                self.cond.wait(min(0.2, max(0.0, t_end - time.monotonic())))
            gone = sorted(lost - self.ready)
            self.given_up |= set(gone)
            wall = time.monotonic() - t0
            self.paused.append({"t": self.world.t, "wall_s": wall, "aircraft": sorted(lost), "not_back": gone})
            self.world.event("info", None, f"clock paused {wall:.1f} s at t={self.world.t:.0f} for aircraft "
                             f"{sorted(lost)}" + (f"; {gone} not back" if gone else "; all back"))

    def summary(self, res: RunResult, wall_s: float) -> dict:
        out = res.summary()
        out["settings"] = res.scenario
        out["provenance"] = provenance()
        ticks = np.asarray(self.tick_wall_s) if self.tick_wall_s else np.zeros(1)
        solve = [t for v in res.solve_times.values() for t in v]
        out["distributed"] = {
            "status": self.status, "run": self.run_id, "epoch": self.world.epoch,
            "authenticated": self.authenticated, "clock": self.clock, "deadline_s": self.deadline_s,
            "speed_factor": self.speed_factor, "steps": int(self.world.k), "wall_s": wall_s,
            "tick_wall_s": {"median": float(np.median(ticks)), "p95": float(np.percentile(ticks, 95)),
                            "max": float(ticks.max()), "total": float(ticks.sum())},
            "solve_time_total_s": float(sum(solve)),
            "joins": {str(k): v for k, v in self.joins.items()},
            "paused": self.paused, "rejoin_wait_s": self.rejoin_wait_s, "ready_after_s": self.ready_after_s,
            "agent_logics": {str(k): v for k, v in sorted(self.agent_logics.items())},
            "commands_missed_live": self.missed_live, "commands_late": self.node.late,
            "percepts_resent": self.node.resent,
            "agents_refused": {str(k): len(v) for k, v in self.node.refused_sessions.items()},
            "realtime_overruns": self.overruns,
            "decode_rejected": {**self.node.stats.snapshot(), **self.stats.snapshot()},
            "trajectory_sha256": trajectory_digest(res),
        }
        out["absent"] = self.absent_intervals()
        if self.sims:  # aircraft flown on hosted daa-sitl by their agents' MAVLink adapters
            out["sitl"] = {str(i): sim.report() for i, sim in self.sims.items()}
            if any(sim.guidance_missed for sim in self.sims.values()):
                out["status"] = "degraded"
                out["degraded"] = out["degraded"] + ["guidance_missed"]
            if any(getattr(sim, "truth_conflicts", 0) for sim in self.sims.values()):
                out["status"] = "degraded"
                out["degraded"] = out["degraded"] + ["sitl_truth_conflict"]
        return out

    def absent_intervals(self) -> dict[str, list[list[float]]]:
        """Per aircraft, the simulated intervals [left, back) during the run when it had no agent
        (``back`` is the end of the run if it never came back)."""
        out: dict[str, list[list[float]]] = {}
        gone: dict[int, float] = {}
        started = False
        for e in self.world.events:
            if e["kind"] == "run_started":
                started = True
            elif started and e["kind"] == "agent_left" and e["ac_id"] not in gone:
                gone[e["ac_id"]] = e["t"]
            elif started and e["kind"] == "agent_joined" and e["ac_id"] in gone:
                out.setdefault(str(e["ac_id"]), []).append([gone.pop(e["ac_id"]), e["t"]])
        for ac, t in gone.items():
            out.setdefault(str(ac), []).append([t, self.world.t])
        return out

    def close(self, kind: str = "stop") -> None:
        """Tell the agents the run is over, until every live agent has acknowledged it or left (at
        most ``STOP_REPEAT_S``: a lossy link loses a stop, not the agents' exit), and release the
        bus entities of the run."""
        for h in (self._join_sub, self._claimant_sub, self._sitl_sub):
            if h is not None:
                h.undeclare()
        t_end = time.monotonic() + STOP_REPEAT_S
        while True:
            self._control(kind)
            with self.cond:
                waiting = self.alive - self.stopped
                if not waiting or time.monotonic() >= t_end:
                    break
                self.cond.wait(STOP_EVERY_S)
        if waiting:
            log.warning("aircraft %s: no acknowledgement of the %s after %g s", sorted(waiting), kind, STOP_REPEAT_S)
        self.stop_unacknowledged = sorted(waiting)
        self._ev_sub.undeclare()
        self._live_sub.undeclare()
        self.node.close()
        for sim in self.sims.values():
            sim.close()
        time.sleep(0.2)  # let the control message leave before the session closes
        self._token.undeclare()
