"""`daa-world`: host one run for agents in other processes (or on other hosts), over Zenoh.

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
  ``--deadline`` seconds; then it advances. A command that has not arrived is missing: the
  aircraft flies its last plan (then wings level) and ``command_missed`` is recorded. Late commands (for an earlier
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

Exit codes: 0 the run completed, 1 a failure (the steps flown are written, ``status: failed``), 2 bad input, 3 the agents did not join in time,
4 completed but degraded (commands clipped, refused or missed, solver fallbacks, SITL guidance
missed; results written),
130 interrupted (partial results written).
"""
from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import logging
import math
import re
import signal
import sys
import threading
import time
from pathlib import Path
from typing import List, Optional

import numpy as np
import typer

from bus_schemas.cli_app import App

from bus_schemas import codec, keys
from bus_schemas import messages as msg
from bus_schemas.security import WORLD as WORLD_ROLE
from bus_schemas.security import CredentialsError, is_loopback, mavlink_key_name, read_mavlink_key, secure_config
from bus_schemas.faults import FaultSpec, FaultyBus
from bus_schemas.zenoh_bus import DEFAULT_LEASE_MS, DEFAULT_PORT, ZenohBus
from world.engine import RunResult, World
from world.node import FALLBACK_PREFIX, WorldNode
from world.provenance import package_version, provenance
from world.scenario import Scenario, ScenarioError, load_scenario, scenario_from_dict, to_toml_dict

log = logging.getLogger("daa.world")

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_NO_AGENTS, EXIT_INTERRUPTED = 0, 1, 2, 3, 130
EXIT_DEGRADED = 4  # finished and written, but commands were clipped or refused, or an MPC flew a fallback
CLOCKS = ("lockstep", "realtime")
# The `daa run --logic` presets (daa.table.LOGICS; a test checks they agree): logic, variant, policy.
LOGIC_PRESETS = {
    "mpc": ("mpc", "sided", "predict"),
    "mpc-paper": ("mpc", "paper", "delay"),
    "acasxu": ("acasxu", "sided", "common"),
}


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


class _DistWorldNode(WorldNode):
    """WorldNode whose command handler runs on Zenoh's threads: guarded by a lock, wakes waiters."""

    def __init__(self, bus, world: World, cond: threading.Condition, realtime: bool, sims: dict):
        self.cond, self.realtime, self.sims = cond, realtime, sims  # sims: the world's hosted SITL aircraft
        self.late = 0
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
        for i in sorted(w.ac):  # as WorldNode.tick, outside the lock (commands may arrive meanwhile)
            self.bus.publish(self.percept_keys[i], codec.encode(w.percept(i)))

    def advance(self, live: set[int]) -> int:
        """Step the world with the commands received; return how many live agents missed."""
        with self.cond:
            w = self.world
            cmds = dict(self.commands)
            self.commands = {}
            missed = 0
            for i in sorted(w.ac):
                if i not in cmds:
                    if i in live:
                        missed += 1
                    w.event("command_missed", i, f"no command for t={w.t:.1f}; flying {w.fallback_command(i)[1]}"
                            + ("" if i in live else " (no agent)"))
                elif cmds[i].status.startswith(FALLBACK_PREFIX):
                    w.event("solver_fallback", i, cmds[i].status)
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
                 sitl_processes: bool = False):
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
        for i, sim in self.sims.items():  # the delay the world drew, in its steps, as for the unicycle
            sim.delay_s = self.world.ac[i].delay_steps * self.world.dt
        self.sitl_processes = bool(sitl_processes)
        self._config_deferred: set[int] = set()  # agents waiting for their aircraft's daa-sitl to be ready
        self.cond = threading.Condition()
        self.alive: set[int] = set()
        self.ready: set[int] = set()
        self.joins: dict[int, int] = {i: 0 for i in self.world.ac}
        self.stats = codec.DecodeStats()
        self.node = _DistWorldNode(bus, self.world, self.cond, realtime=(clock == "realtime"), sims=self.sims)
        self.tick_wall_s: list[float] = []
        self.on_tick = None  # called with the world after each step (a recorder's log_tick)
        self.missed_live = 0
        self.overruns = 0
        self.status = "created"
        self.progress_every_s = float(progress_every_s)
        self._token = bus.declare_token(keys.world_alive(run_id))
        self._ev_sub = bus.subscribe(keys.events(run_id), self._on_event)
        self._live_sub = bus.subscribe_liveliness(keys.alive_all(run_id), self._on_liveliness, history=True)
        self.claims: dict[int, tuple[str, float]] = {}  # aircraft -> (session, monotonic s) handed out at join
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

    def _on_join(self, key: str, payload: bytes) -> None:
        req = codec.safe_decode(payload, msg.JoinRequest, self.stats, log, key=key)
        if req is None or req.run != self.run_id:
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
        """The world's config for ``ac`` plus the clock the agent must follow (ignored by the logics)."""
        cfg = self.world.agent_config(ac)
        extra = {}
        if ac in self.sims:  # what its adapter needs: the frame's origin (the agent is told its address)
            o = self.world.scenario.origin
            extra = {"sitl.origin_lat_deg": o.lat_deg, "sitl.origin_lon_deg": o.lon_deg, "sitl.origin_alt_m": o.alt_m}
        return dataclasses.replace(cfg, params={**cfg.params, "dist.clock": self.clock,
                                                "dist.intent_wait_s": 0.5 * self.deadline_s, **extra})

    def _on_event(self, key: str, payload: bytes) -> None:
        ev = codec.safe_decode(payload, msg.Event, self.stats, log, key=key)
        if ev is not None and ev.kind == "agent_gave_up" and ev.ac_id in self.world.ac:
            with self.cond:  # a second agent that found the aircraft taken
                self.node.refused_sessions.setdefault(ev.ac_id, set()).add(ev.detail)
                self.world.event("agent_refused", ev.ac_id, f"a second agent gave up: {ev.detail}"[:200])
            log.warning("aircraft %d: a second agent gave up (%s)", ev.ac_id, ev.detail)
            return
        if ev is None or ev.kind != "agent_joined" or ev.ac_id not in self.world.ac:
            return
        with self.cond:
            if ev.ac_id in self.alive:
                self.ready.add(ev.ac_id)
                log.info("aircraft %d: agent configured", ev.ac_id)
                self.cond.notify_all()

    # -- the run ----------------------------------------------------------------------------------
    def wait_for_agents(self, timeout_s: float, stop: threading.Event | None = None) -> bool:
        """Wait until every aircraft has a ready agent; False on timeout."""
        t_end = time.monotonic() + timeout_s
        want = set(self.world.ac)
        with self.cond:
            while not (want <= self.ready and all(s.ready.is_set() for s in self.sims.values())):
                left = t_end - time.monotonic()
                if left <= 0 or (stop is not None and stop.is_set()):
                    return False
                self._idle_sims()
                self.cond.wait(min(left, 0.02 if self.sims else 0.2))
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
                msg.RunControl(self.run_id, kind, float(s.duration_s), float(s.dt_s), int(s.seed))))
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
        while not w.done:
            if stop.is_set():
                raise Interrupted()
            k = w.k
            with self.cond:
                self.node.awaited = set(self.alive & self.ready)
            t0 = time.monotonic()
            if self.clock == "realtime":
                lag = t0 - (t_start + k * period)
                if lag > 0.5 * period:
                    self.overruns += 1
            self.node.tick()
            if self.clock == "lockstep":
                t_dead = t0 + self.deadline_s
                with self.cond:
                    while True:
                        waiting = (self.node.awaited & self.alive) - set(self.node.commands)
                        left = t_dead - time.monotonic()
                        if not waiting or left <= 0 or stop.is_set():
                            break
                        self._idle_sims()
                        self.cond.wait(min(left, 0.005 if self.sims else 0.2))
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

    def summary(self, res: RunResult, wall_s: float) -> dict:
        out = res.summary()
        out["settings"] = res.scenario
        out["provenance"] = provenance()
        ticks = np.asarray(self.tick_wall_s) if self.tick_wall_s else np.zeros(1)
        solve = [t for v in res.solve_times.values() for t in v]
        out["distributed"] = {
            "status": self.status, "run": self.run_id, "clock": self.clock, "deadline_s": self.deadline_s,
            "speed_factor": self.speed_factor, "steps": int(self.world.k), "wall_s": wall_s,
            "tick_wall_s": {"median": float(np.median(ticks)), "p95": float(np.percentile(ticks, 95)),
                            "max": float(ticks.max()), "total": float(ticks.sum())},
            "solve_time_total_s": float(sum(solve)),
            "joins": {str(k): v for k, v in self.joins.items()},
            "commands_missed_live": self.missed_live, "commands_late": self.node.late,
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
        """Tell the agents the run is over and release the bus entities of the run."""
        for h in (self._live_sub, self._ev_sub, self._join_sub, self._sitl_sub):
            if h is None:
                continue
            h.undeclare()
        self._control(kind)
        self.node.close()
        for sim in self.sims.values():
            sim.close()
        time.sleep(0.2)  # let the control message leave before the session closes
        self._token.undeclare()


# --- command line --------------------------------------------------------------------------------
def _delay_value(delay: str):
    if delay in ("auto", "quick", "slow", "stoch"):
        return delay
    try:
        v = float(delay)
    except ValueError:
        raise ValueError(f"--delay must be auto, quick, slow, stoch or seconds, got {delay!r}") from None
    if not (v >= 0.0) or not math.isfinite(v):
        raise ValueError(f"--delay in seconds must be finite and >= 0, got {delay!r}")
    return v


def build_scenario(a: argparse.Namespace) -> Scenario:
    """The scenario of the command line: a file, or one encounter of the paper grid."""
    from world.grid import DURATION_S, T_CPA_S, check_on_grid, paper_encounter

    if a.scenario is not None:
        clash = getattr(a, "grid_given", [])
        if clash:
            raise ValueError(f"--scenario sets the whole encounter; {', '.join('--' + n.replace('_', '-') for n in clash)} "
                             "would be ignored: set it in the file instead")
        sc = load_scenario(a.scenario)
        if a.duration is not None:
            sc = scenario_from_dict({**to_toml_dict(sc), "duration_s": a.duration}, str(a.scenario))
        if a.seed is not None:
            sc = scenario_from_dict({**to_toml_dict(sc), "seed": a.seed}, str(a.scenario))
        return sc
    if a.logic not in LOGIC_PRESETS:
        raise ValueError(f"--logic must be one of {', '.join(LOGIC_PRESETS)}, got {a.logic!r}")
    if a.equipage not in ("partial", "all"):
        raise ValueError(f"--equipage must be partial or all, got {a.equipage!r}")
    if a.policy is not None and a.policy not in ("common", "delay", "predict"):
        raise ValueError(f"--policy must be common, delay or predict, got {a.policy!r}")
    check_on_grid(a.track, a.speed, a.any_geometry)
    lg, variant, pol = LOGIC_PRESETS[a.logic]
    return paper_encounter(a.track, a.speed, a.equipage, delay=_delay_value(a.delay),
                           sensor_errors=a.sensor_errors, seed=a.seed or 0, logic=lg, variant=variant,
                           policy=a.policy or pol, t_cpa=T_CPA_S if a.t_cpa is None else a.t_cpa,
                           duration=DURATION_S if a.duration is None else a.duration,
                           dynamics=None if a.dynamics == "unicycle" else a.dynamics)


SCENARIO_PANEL = "Scenario (a file, or the paper grid options of `daa run`)"
NETWORK_PANEL, CLOCK_PANEL, OUTPUT_PANEL = "Network", "Clock", "Output"
app = App()


def _version(value: bool) -> None:
    if value:
        typer.echo(f"daa-world {package_version()}")
        raise typer.Exit()


CHOICES = {"equipage": ("partial", "all"), "dynamics": ("unicycle", "sitl"), "mode": ("router", "peer"),
           "clock": CLOCKS, "sitl": ("hosted", "process")}


@app.command(help="Host one DAA run for daa-agent processes over Zenoh.")
def _command(
    ctx: typer.Context,
    scenario: Optional[Path] = typer.Option(None, "--scenario", "-s", rich_help_panel=SCENARIO_PANEL,
                                            help="TOML scenario file (the whole encounter: no grid option "
                                                 "beside it but --seed and --duration)"),
    track: float = typer.Option(90.0, rich_help_panel=SCENARIO_PANEL,
                                help="AC2 relative track, deg (paper grid: 45, 90, 135, 180; others with --any-geometry)"),
    speed: float = typer.Option(120.0, rich_help_panel=SCENARIO_PANEL,
                                help="AC2 speed, kt (paper grid: 120 or 140; others with --any-geometry)"),
    any_geometry: bool = typer.Option(False, "--any-geometry", metavar="", rich_help_panel=SCENARIO_PANEL,
                                      help="accept a --track / --speed outside the paper's grid"),
    delay: str = typer.Option("auto", rich_help_panel=SCENARIO_PANEL, help="auto | quick | slow | stoch | seconds"),
    equipage: str = typer.Option("partial", rich_help_panel=SCENARIO_PANEL, help="partial | all"),
    logic: str = typer.Option("mpc", rich_help_panel=SCENARIO_PANEL, help="mpc | mpc-paper | acasxu"),
    policy: Optional[str] = typer.Option(None, rich_help_panel=SCENARIO_PANEL,
                                         help="common | delay | predict (default: the logic's own)"),
    sensor_errors: bool = typer.Option(False, "--sensor-errors", metavar="", rich_help_panel=SCENARIO_PANEL,
                                       help="AR(1) surveillance errors"),
    seed: Optional[int] = typer.Option(None, rich_help_panel=SCENARIO_PANEL,
                                       help="seed of every random draw (default 0 / the file's)"),
    t_cpa: Optional[float] = typer.Option(None, "--t-cpa", rich_help_panel=SCENARIO_PANEL,
                                          help="grid: planned closest approach, s (default 300)"),
    duration: Optional[float] = typer.Option(None, rich_help_panel=SCENARIO_PANEL,
                                             help="simulated seconds (default 600 / the file's)"),
    dynamics: str = typer.Option("unicycle", rich_help_panel=SCENARIO_PANEL,
                                 help="unicycle | sitl. grid: sitl flies every equipped aircraft on a JSBSim autopilot hosted here, "
                                      "which its agent must fly with `daa-agent --autopilot`"),
    sitl_mavlink: Optional[List[str]] = typer.Option(None, "--sitl-mavlink", metavar="ID=URL",
                                                     rich_help_panel=SCENARIO_PANEL,
                                                     help="where aircraft ID's hosted autopilot listens, repeatable "
                                                          f"(default udpin:127.0.0.1:{SITL_BASE_PORT}+ID)"),
    sitl: str = typer.Option("hosted", rich_help_panel=SCENARIO_PANEL,
                             help="hosted | process: SITL aircraft flown here, or each by its own `daa-sitl --id N "
                                  "--world ENDPOINT` process, which joins like an agent (lock-step; with --secure, "
                                  "as sitl-N of `daa keys --sitl`)"),
    run: str = typer.Option("dist", rich_help_panel=NETWORK_PANEL, help="run id: the agents must use the same"),
    listen: Optional[List[str]] = typer.Option(None, metavar="ENDPOINT", rich_help_panel=NETWORK_PANEL,
                                               help=f"zenoh endpoint to listen on, repeatable (default "
                                                    f"tcp/127.0.0.1:{DEFAULT_PORT}, or tls/0.0.0.0:{DEFAULT_PORT} "
                                                    "with --secure)"),
    zenoh_config: Optional[Path] = typer.Option(None, "--zenoh-config", metavar="FILE", rich_help_panel=NETWORK_PANEL,
                                                help="a Zenoh JSON5 configuration of your own as the base: the options "
                                                     "here (mode, endpoints, lease, no scouting, --secure) are written "
                                                     "over it, the rest of the file is kept"),
    secure: Optional[Path] = typer.Option(None, metavar="DIR", rich_help_panel=NETWORK_PANEL,
                                          help="credentials folder made by `daa keys`: mTLS links and access control "
                                               "(aircraft N may publish only its own intent, command and token; only "
                                               "the world configures and ticks)"),
    connect: Optional[List[str]] = typer.Option(None, metavar="ENDPOINT", rich_help_panel=NETWORK_PANEL,
                                                help="zenoh endpoint to connect to, repeatable (optional)"),
    mode: str = typer.Option("router", rich_help_panel=NETWORK_PANEL, help="router | peer: zenoh mode"),
    lease_ms: int = typer.Option(DEFAULT_LEASE_MS, "--lease-ms", rich_help_panel=NETWORK_PANEL,
                                 help="zenoh link lease, ms"),
    clock: str = typer.Option("lockstep", rich_help_panel=CLOCK_PANEL, help=" | ".join(CLOCKS)),
    deadline: float = typer.Option(10.0, rich_help_panel=CLOCK_PANEL, help="lockstep: seconds to await each command"),
    speed_factor: float = typer.Option(1.0, "--speed-factor", rich_help_panel=CLOCK_PANEL,
                                       help="realtime: simulated seconds per wall second"),
    join_timeout: float = typer.Option(120.0, "--join-timeout", rich_help_panel=CLOCK_PANEL,
                                       help="seconds to wait for all agents"),
    out: Optional[Path] = typer.Option(None, rich_help_panel=OUTPUT_PANEL, help="write the results (JSON) to this file"),
    record: Optional[Path] = typer.Option(None, metavar="FILE.rrd", rich_help_panel=OUTPUT_PANEL,
                                          help="record the world's side in Rerun (truth, commands issued and in "
                                               "effect, separation, well-clear and NMAC status, settings); join the "
                                               "agents' files with daa merge-recordings"),
    progress: float = typer.Option(0.0, metavar="SECONDS", rich_help_panel=OUTPUT_PANEL,
                                   help="print the simulated time every SECONDS simulated seconds (0: never)"),
    faults: Optional[str] = typer.Option(None, metavar="drop=P,delay=S,dup=P,seed=N", rich_help_panel=NETWORK_PANEL,
                                         help="for tests: lose, delay (uniform on [0, 2S] s, so also reorder) and "
                                              "duplicate what this process publishes (bus_schemas/faults.py)"),
    verbose: bool = typer.Option(False, "--verbose", "-v", metavar="", rich_help_panel=OUTPUT_PANEL),
    version: bool = typer.Option(False, "--version", metavar="", callback=_version, is_eager=True,
                                 help="print the version and exit"),
) -> None:
    options = dict(locals())
    del options["version"], options["ctx"]
    raise typer.Exit(_main(_namespace(options, ctx)))


# grid options that a --scenario file overrides: given beside it, they would be ignored
GRID_OPTIONS = ("track", "speed", "any_geometry", "delay", "equipage", "logic", "policy", "sensor_errors", "t_cpa",
                "dynamics")


def _namespace(options: dict, ctx: typer.Context | None = None) -> argparse.Namespace:
    srcs = {n: ctx.get_parameter_source(n) for n in GRID_OPTIONS} if ctx is not None else {}
    # by name: typer may vendor click
    options["grid_given"] = [n for n, src in srcs.items() if src is not None and src.name != "DEFAULT"]
    for name in ("sitl_mavlink", "connect"):  # repeatable, none given: an empty list
        options[name] = list(options[name] or [])
    if options["listen"] is not None:
        options["listen"] = list(options["listen"]) or None
    return argparse.Namespace(**options)


def parse_args(argv: list[str]) -> argparse.Namespace:
    """The options of a daa-world command line, parsed as the command does (for tools and tests)."""
    ctx = typer.main.get_command(app).make_context("daa-world", list(argv))
    return _namespace(dict(ctx.params), ctx)


def _network(a: argparse.Namespace, sc: Scenario) -> tuple[list[str], dict | None]:
    """Listen endpoints and the Zenoh settings of --secure; warns about an open, insecure world."""
    if a.secure is None:
        listen = a.listen if a.listen is not None else [f"tcp/127.0.0.1:{DEFAULT_PORT}"]
        exposed = [ep for ep in listen if not is_loopback(ep)]
        if exposed:
            print(f"warning: listening on {', '.join(exposed)} without --secure: any process that reaches it "
                  "can read the run and steer any aircraft (see `daa keys`)", file=sys.stderr, flush=True)
        return listen, None
    listen = a.listen if a.listen is not None else [f"tls/0.0.0.0:{DEFAULT_PORT}"]
    plain = [ep for ep in listen + list(a.connect) if not ep.startswith("tls/")]
    if plain:
        raise ValueError(f"--secure needs tls/ endpoints, got {', '.join(plain)}")
    sitl = [ac.id for ac in sc.aircraft if ac.dynamics == "sitl"] if a.sitl == "process" else []
    return listen, secure_config(a.secure, WORLD_ROLE, [ac.id for ac in sc.aircraft], sitl)


def _write(out: Path | None, summary: dict) -> None:
    if out is None:
        return
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(json.dumps(summary, indent=1))
    tmp.replace(out)


def main(argv: list[str] | None = None) -> int:
    """Run the command line ``argv`` (default: this process's); its exit code."""
    try:
        app(args=argv, prog_name="daa-world")
    except SystemExit as e:  # typer always ends by exiting: its code is the command's
        return e.code if isinstance(e.code, int) else (0 if e.code is None else EXIT_BAD_INPUT)
    return EXIT_OK


def _main(a: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO if a.verbose else logging.WARNING,
                        format="%(asctime)s daa-world %(levelname)s %(message)s")
    try:
        for name, allowed in CHOICES.items():
            if getattr(a, name) not in allowed:
                raise ValueError(f"--{name} must be {' or '.join(allowed)}, got {getattr(a, name)!r}")
        sc = build_scenario(a)
        faults = None if a.faults is None else FaultSpec.parse(a.faults)
        if not re.fullmatch(msg.RUN_ID_PATTERN, a.run):
            raise ValueError(f"--run must match {msg.RUN_ID_PATTERN}, got {a.run!r}")
        if a.deadline <= 0 or a.speed_factor <= 0 or a.join_timeout <= 0:
            raise ValueError("--deadline, --speed-factor and --join-timeout must be positive")
    except (ScenarioError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT

    stop = threading.Event()
    state = {"completed": False}

    def on_signal(signum, frame):
        if state["completed"]:  # results are written: just leave promptly
            raise SystemExit(EXIT_OK)
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        listen, extra = _network(a, sc)
        bus = ZenohBus(mode=a.mode, listen=listen, connect=a.connect, lease_ms=a.lease_ms, extra_config=extra,
                       config_file=a.zenoh_config)
        if faults is not None:
            bus = FaultyBus(bus, faults)
    except CredentialsError as err:
        print(f"error: --secure: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except ValueError as err:  # endpoints, --secure, --zenoh-config: bad input, named
        print(f"error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except ConnectionError as err:
        print(f"error: {err}", file=sys.stderr)
        return EXIT_FAILED
    try:
        urls = {}
        for item in a.sitl_mavlink:
            ac, sep, url = item.partition("=")
            if not sep or not ac.strip().isdigit() or not url:
                raise ValueError(f"--sitl-mavlink must be ID=URL, got {item!r}")
            urls[int(ac)] = url
        dw = DistributedWorld(bus, sc, a.run, clock=a.clock, deadline_s=a.deadline, speed_factor=a.speed_factor,
                              progress_every_s=a.progress, sitl_mavlink=urls, mavlink_keys=a.secure,
                              sitl_processes=(a.sitl == "process"))
    except (ValueError, RuntimeError, OSError) as err:  # a SITL aircraft that cannot be built or bound
        print(f"error: {err}", file=sys.stderr)
        bus.close()
        return EXIT_BAD_INPUT
    rec = None
    if a.record is not None:
        from world.recording import WorldRecorder

        try:
            rec = WorldRecorder(a.run, a.record)
        except Exception as err:  # a folder that cannot be written: named, before any agent joins
            print(f"error: --record {a.record}: {err}", file=sys.stderr)
            dw.close("abort")
            bus.close()
            return EXIT_BAD_INPUT
        rec.start(dw.world)  # settings, routes, series styles, sample k = 0
        dw.on_tick = rec.log_tick
    print(f"daa-world: run {a.run!r}, scenario {sc.name}, {len(dw.world.ac)} aircraft, clock {a.clock}; "
          f"listening on {', '.join(listen)}", flush=True)
    code, kind = EXIT_FAILED, "abort"
    t0 = time.monotonic()
    try:
        if not dw.wait_for_agents(a.join_timeout, stop):
            if stop.is_set():
                code = EXIT_INTERRUPTED
                return code
            no_sitl = dw.missing_sitl()
            print(f"error: no agent for aircraft {dw.missing_agents()} after {a.join_timeout:g} s"
                  + (f"; no daa-sitl process ready for aircraft {no_sitl}" if no_sitl else ""), file=sys.stderr)
            code = EXIT_NO_AGENTS
            return code
        print(f"daa-world: all {len(dw.world.ac)} agents ready; running", flush=True)
        t_run = time.monotonic()
        try:
            res = dw.run(stop)
        except Interrupted:
            dw.status = "interrupted"
            dw.world.event("run_aborted", None, "interrupted")
            code = EXIT_INTERRUPTED
            try:
                res = dw.world.result()
            except Exception:  # too few steps to score
                log.exception("no partial result")
                _write(a.out, {"scenario": sc.name, "settings": to_toml_dict(sc), "events": dw.world.events,
                               "distributed": {"status": "interrupted", "steps": dw.world.k}})
                return code
            _write(a.out, dw.summary(res, time.monotonic() - t_run))
            print(f"interrupted at t={dw.world.t:.0f} s; partial results: {a.out}", file=sys.stderr)
            return code
        summary = dw.summary(res, time.monotonic() - t_run)
        if faults is not None:
            summary["distributed"]["faults"] = {"spec": dataclasses.asdict(faults), "published": bus.counts}
        _write(a.out, summary)
        state["completed"] = True
        code, kind = EXIT_OK, "stop"
        m = res.metrics
        print(f"{sc.name}  LDWC {'yes' if m.ldwc else 'no'}  NMAC {'yes' if m.nmac else 'no'}  "
              f"HMD {m.hmd_m:.0f} m  AFD {m.afd_m:.0f} m  ({time.monotonic() - t0:.1f} s wall; "
              f"{summary['commands_missed']} commands missed, "
              f"{summary['distributed']['commands_missed_live']} of them by a live agent)", flush=True)
        if a.out is not None:
            print(f"results: {a.out}", flush=True)
        if summary["degraded"]:  # the run's own reasons and the distributed ones (e.g. guidance_missed)
            def nonzero(counts) -> str:  # per aircraft, only those it happened to
                return ", ".join(f"{k}: {v}" for k, v in counts.items() if v) if isinstance(counts, dict) \
                    else str(counts or "none")
            print(f"warning: degraded run ({', '.join(summary['degraded'])}): clipped {nonzero(summary['commands_clipped']) or 'none'}, "
                  f"refused {nonzero(summary['commands_refused']) or 'none'}, solver fallbacks {summary['solver_fallbacks']}, "
                  f"absent {summary['absent'] or 'none'}", file=sys.stderr)
            code = EXIT_DEGRADED
        return code
    except Exception as err:  # a simulator or the bus failed mid-run: the steps flown are kept, marked failed
        log.exception("run failed")
        dw.status = "failed"
        dw.world.event("run_aborted", None, f"failed: {type(err).__name__}: {err}"[:200])
        try:
            partial = dw.summary(dw.world.result(), time.monotonic() - t0)
            partial["status"], partial["error"] = "failed", f"{type(err).__name__}: {err}"
        except Exception:  # too few steps to score
            partial = {"scenario": sc.name, "settings": to_toml_dict(sc), "events": dw.world.events, "status": "failed",
                       "error": f"{type(err).__name__}: {err}", "distributed": {"status": "failed", "steps": dw.world.k}}
        _write(a.out, partial)
        print(f"error: the run failed at t={dw.world.t:.0f} s: {err}" + (f"; partial results: {a.out}" if a.out else ""),
              file=sys.stderr)
        return EXIT_FAILED
    finally:
        try:
            dw.close(kind)
        finally:
            if rec is not None:
                rec.close()  # what was recorded is kept, whatever ended the run
            bus.close()


def cli() -> None:
    sys.exit(main())


if __name__ == "__main__":
    cli()
