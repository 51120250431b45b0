"""The world on a bus: publishes configs and each tick one Percept per aircraft; collects commands.

Lock-step clock: ``tick()`` publishes tick t to every aircraft and returns; the caller waits for
the commands (in-process they have arrived when ``tick()`` returns), then calls ``advance()``.
"""
from __future__ import annotations

import logging

from bus_schemas import codec, keys
from bus_schemas import messages as msg
from world.engine import World

log = logging.getLogger("daa.world")
FALLBACK_PREFIX = "fallback:"  # a command status that says the agent's solver failed (agent.mpc_logic)


class WorldNode:
    def __init__(self, bus, world: World):
        self.bus, self.world, self.run = bus, world, world.run_id
        self.stats = codec.DecodeStats()
        self.commands: dict[int, msg.Command] = {}
        self.owner: dict[int, str] = {}  # aircraft -> the session of the agent whose commands it takes
        self.refused_sessions: dict[int, set[str]] = {}
        self.on_command = None  # optional hook(Command), e.g. for recording
        # inline (on the transport's thread): both only decode and record, and the main thread,
        # which waits for the commands, is woken one hand-off sooner
        self._sub = bus.subscribe(keys.cmd_all(self.run), self._on_cmd, inline=True)
        # the agents' plans: what an aircraft flies if its commands stop (World.fallback_command);
        # only of aircraft with a DAA logic: one without (a route follower) publishes no plan, and
        # its intents (for its neighbours) need not reach the world at all
        self._intents: dict[int, bytes] = {}
        world.plan_source = self._load_plan
        self._intent_subs = [bus.subscribe(keys.intent(self.run, i), self._on_intent, inline=True)
                             for i in sorted(world.ac) if world.has_daa(i)]
        self.percept_keys = {i: keys.percept(self.run, i) for i in sorted(world.ac)}  # built once, used every tick

    def send_configs(self) -> None:
        for i in sorted(self.world.ac):
            self.bus.publish(keys.config(self.run, i), codec.encode(self.world.agent_config(i)))

    def _on_cmd(self, key: str, payload: bytes) -> None:
        c = self.authentic_command(key, payload, lambda t: t == self.world.t)
        if c is None:
            return
        self.commands[c.ac_id] = c
        if self.on_command is not None:
            self.on_command(c)

    def authentic_command(self, key: str, payload: bytes, tick_ok) -> msg.Command | None:
        """The command in ``payload`` if it is valid, bound to its key, of one of the run's aircraft,
        for a tick ``tick_ok`` accepts, and from the agent that holds the aircraft; else None
        (counted, by reason). Every clock takes commands through here."""
        c = codec.safe_decode(payload, msg.Command, self.stats, log)
        if c is None:
            return None
        if keys.parse_ac(key) != c.ac_id:  # the key is what the transport's access control proves
            self.stats.record("Command.ac_id: not the aircraft of its key")
            return None
        if c.ac_id not in self.world.ac or not tick_ok(c.t):
            self.stats.record("Command.t: not for this tick")
            return None
        return c if self._owned_by(c) else None

    def _owned_by(self, c: msg.Command) -> bool:
        """One agent per aircraft: the first session that commands it keeps it (until its agent
        leaves); another session's commands are refused, recorded once, and that agent is told."""
        owner = self.owner.setdefault(c.ac_id, c.session)
        if c.session == owner:
            return True
        self.stats.record("Command.session: a second agent for this aircraft")
        self.refuse(c.ac_id, c.session, owner)
        return False

    def refuse(self, ac: int, session: str, owner: str) -> None:
        """Refuse a second agent for ``ac`` (recorded once) and tell it, and every agent, on the
        world's events key: its neighbours drop that session's intents."""
        seen = self.refused_sessions.setdefault(ac, set())
        if session not in seen:
            seen.add(session)
            self.world.event("agent_refused", ac, f"a second agent (session {session!r}); "
                             f"aircraft kept by session {owner!r}")
            log.warning("aircraft %d: refused a second agent (session %s)", ac, session)
        self.bus.publish(keys.events(self.run), codec.encode(
            msg.Event(self.run, self.world.t, "agent_refused", ac, f"session={session}")))

    def _on_intent(self, key: str, payload: bytes) -> None:
        ac = keys.parse_ac(key)
        if ac in self.world.ac:  # kept as bytes: decoded only if the aircraft's commands stop
            self._intents[ac] = payload

    def _load_plan(self, ac: int) -> None:
        payload = self._intents.pop(ac, None)
        if payload is None:
            return  # none newer than the plan already noted
        it = codec.safe_decode(payload, msg.Intent, self.stats, log)
        if it is not None and it.ac_id == ac:  # bound to its key, as commands are
            self.world.note_plan(ac, it.plan)

    def tick(self) -> None:
        self.commands = {}
        w = self.world
        for i in w.flying:  # an aircraft not yet entered, or gone from the airspace, is told nothing
            self.bus.publish(self.percept_keys[i], codec.encode(w.percept(i)))

    def advance(self) -> None:
        w = self.world
        for i in w.flying:
            if i not in self.commands:
                w.event("command_missed", i, f"no command for t={w.t:.1f}; flying {w.fallback_command(i)[1]}")
            elif self.commands[i].status.startswith(FALLBACK_PREFIX):
                w.event("solver_fallback", i, self.commands[i].status)
        cmds = self.decided(self.commands)
        w.step({i: c.turn_rate for i, c in cmds.items()}, {i: c.solve_time_s for i, c in cmds.items()})

    def decided(self, commands: dict[int, msg.Command]) -> dict[int, msg.Command]:
        """The commands that carry a decision: one whose logic raised (``DECISION_FAILED``) is
        recorded, and its aircraft flies its fallback as for a missing command (the run is degraded)."""
        failed = [i for i, c in commands.items() if c.status.startswith(msg.DECISION_FAILED)]
        for i in failed:
            self.world.event("decision_failed", i, f"{commands[i].status}; flying {self.world.fallback_command(i)[1]}"[:200])
        return {i: c for i, c in commands.items() if i not in failed} if failed else commands

    def close(self) -> None:
        self._sub.undeclare()
        for sub in self._intent_subs:
            sub.undeclare()
