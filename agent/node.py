"""The agent on a bus: subscribes to what its aircraft is told, publishes intent and commands.

Transport-agnostic: works on any ``bus_schemas.bus.Bus`` (the in-memory bus or Zenoh).
Each tick the world sends this aircraft one ``Percept`` (its own state and its observations of
the neighbours); the percept is the trigger to decide. Corrupt messages are counted and dropped, never fatal.
"""
from __future__ import annotations

import logging

from agent.core import AgentCore
from bus_schemas import codec, keys
from bus_schemas import messages as msg

log = logging.getLogger("daa.agent")


DECISION_FAILED = msg.DECISION_FAILED


class AgentNode:
    session = ""  # this agent process, in its commands and intents ("" in-process: one agent per aircraft)

    def __init__(self, bus, run: str, ac_id: int, config: msg.AgentConfig | None = None):
        self.bus, self.run, self.ac_id = bus, run, ac_id
        self.stats = codec.DecodeStats()
        self.failure: str | None = None  # why this aircraft's logic could not be built
        self.decisions_failed = 0
        self.last_sent: tuple[int, float, list[tuple[str, bytes]]] | None = None  # (epoch, t, [(key, payload)])
        self.core: AgentCore | None = AgentCore(config, self.session) if config is not None else None
        self._subs = [
            bus.subscribe(keys.config(run, ac_id), self._on_config),
            bus.subscribe(keys.percept(run, ac_id), self._on_percept),
        ]
        self._intent_sub = bus.subscribe(keys.intent_all(run), self._on_intent)
        if self.core is not None:
            self._read_intents(self.core.reads_intents)

    def _read_intents(self, wanted: bool) -> None:
        """Subscribe to the neighbours' intents only while the logic reads them: a route follower,
        ACAS Xu or an unequipped aircraft is not sent them at all (with 10 aircraft, 100 fewer
        deliveries a tick through the router and into Python)."""
        if wanted and self._intent_sub is None:
            self._intent_sub = self.bus.subscribe(keys.intent_all(self.run), self._on_intent)
        elif not wanted and self._intent_sub is not None:
            self._intent_sub.undeclare()
            self._intent_sub = None

    def _decode(self, payload: bytes, kind: type):
        return codec.safe_decode(payload, kind, self.stats, log)

    def adapt_config(self, cfg: msg.AgentConfig) -> msg.AgentConfig:
        """The config the logic is built from: the world's (a distributed agent may bring its own logic)."""
        return cfg

    def _on_config(self, key: str, payload: bytes) -> None:
        cfg = self._decode(payload, msg.AgentConfig)
        if cfg is not None and cfg.ac_id == self.ac_id:
            try:
                self.core = AgentCore(self.adapt_config(cfg), self.session)
                self._read_intents(self.core.reads_intents)
            except Exception as err:  # the aircraft cannot decide: never fly it on as if unequipped
                self.core = None
                self.failure = f"aircraft {self.ac_id}: its {cfg.logic} logic cannot be built: {err}"
                log.error("%s", self.failure)

    def _on_intent(self, key: str, payload: bytes) -> None:
        # not decoded at all: our own intent, and every intent while our logic reads none (a route
        # follower, ACAS Xu, an unequipped aircraft): with 10 aircraft that is 90 decodes a tick
        sender = keys.parse_ac(key)
        if self.core is None or not self.core.reads_intents or sender == self.ac_id:
            return
        it = self._decode(payload, msg.Intent)
        if it is not None and sender != it.ac_id:  # bound to its key, as the world binds commands
            self.stats.record("Intent.ac_id: not the aircraft of its key")
            return
        if it is not None and self.core is not None:
            self.core.on_intent(it)

    def _on_percept(self, key: str, payload: bytes) -> None:
        p = self._take_percept(payload)
        if p is not None and self.core is not None:
            self.decide(p)

    def _take_percept(self, payload: bytes) -> msg.Percept | None:
        """The decoded percept if it is valid and this aircraft's, else None (counted)."""
        p = self._decode(payload, msg.Percept)
        if p is not None and p.ac_id != self.ac_id:
            self.stats.record("Percept.ac_id: not this aircraft")
            return None
        core = self.core
        if p is not None and core is not None and p.epoch != core.cfg.epoch:
            self.stats.record("Percept.epoch: another run")  # a world started again: its config comes first
            return None
        return p

    def decide(self, p: msg.Percept) -> None:
        try:
            cmd, intent = self.core.step(self.own_state(p), p.observations)
            cmd = self.actuate(cmd)
        except Exception as err:  # a failed decision must not kill the agent, nor hold the world's clock:
            # it says so at once, and the world flies the aircraft's last plan and marks the run degraded
            log.exception("aircraft %d: decision failed at t=%.1f", self.ac_id, p.t)
            self.decisions_failed += 1
            self.bus.publish(keys.cmd(self.run, self.ac_id), codec.encode(msg.Command(
                self.run, self.ac_id, p.t, 0.0, 0.0, f"{DECISION_FAILED}{type(err).__name__}: {err}"[:64],
                self.session)))
            return
        sent = [(keys.intent(self.run, self.ac_id), codec.encode(intent)),
                (keys.cmd(self.run, self.ac_id), codec.encode(cmd))]
        self.last_sent = (p.epoch, p.t, sent)  # what the tick was answered with (agent.session resends it)
        for key, data in sent:
            self.bus.publish(key, data)

    def own_state(self, p: msg.Percept) -> msg.AircraftState:
        """The aircraft's own state for the decision: the world's, unless it has an autopilot."""
        return p.state

    def actuate(self, cmd: msg.Command) -> msg.Command:
        """Pass the command to the aircraft's autopilot, if it has one; the command to publish."""
        return cmd

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self._read_intents(False)
