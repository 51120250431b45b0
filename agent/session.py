"""The agent's side of a distributed run: one aircraft's agent on Zenoh (the world's side is
``world.session``; the command line that runs it is ``agent.main``, `daa-agent`).

Agent side only: this module never imports ``world``. It connects to the world's Zenoh router
(``--connect tcp/HOST:PORT``, default tcp/127.0.0.1:7447), declares its subscriptions and then its
liveliness token ``daa/{run}/ac/{id}/alive``, receives its ``AgentConfig`` from the world (sent
whenever the token appears; if none comes within 5 s the token is declared again, which makes the
world send it again; never once one has come, however long its logic takes to build on a loaded
host: each new token would be a leave and a join at the world, and one more config), builds its
logic, answers ``Event(agent_joined, "configured")`` and runs an ``AgentNode``. It exits on ``RunControl`` stop/abort, on SIGTERM/SIGINT (exit code 0), or when the
world's token ``daa/{run}/world/alive`` goes away (exit code 1).

Ids handed out at join (``--id auto``). Without credentials the agent first publishes a
``JoinRequest`` with its random session id on ``daa/{run}/join`` (again every second) until the world
answers on ``daa/{run}/join/{session}`` with the lowest aircraft that has no agent and no recent claim
(``world.main.DistributedWorld._on_join``); then it joins as ``--id N`` would. Every aircraft taken:
exit code 3. With ``--secure DIR`` the id is the one aircraft certificate in DIR, since the world's
access control admits that certificate on that aircraft's keys only.

Threads. The bus's callbacks (its dispatcher thread; the percept's inline, on Zenoh's receive
thread) only decode small messages and queue them. One worker thread handles configs and percepts
in the order they reach it and runs the decision (the MPC solve), so Zenoh's threads -- and with
them liveliness and keep-alives -- are never blocked by a solve. A percept can overtake a config
sent just before it (the config goes through the dispatcher); it then finds the aircraft not yet
configured and is dropped. That happens only at a rejoin: the world starts ticking only once
every agent has acknowledged its config.

Lock-step determinism (the agent's half; the world's half is in ``world.main``). ``AgentCore``
decides at tick t with each neighbour's newest intent published *before* t, which in an in-process
run is its intent of t-1. Over Zenoh the neighbours' intents travel on other links than the
world's percepts, so the percept of t can arrive before a neighbour's intent of t-1. Before deciding at
t the agent therefore waits (at most ``AgentConfig.clock.intent_wait_s``, sent by the world, half
the world's deadline) until it holds the intent of t-1 of every *expected* neighbour: one whose
liveliness token is present, that the world reports (an observation at t), and that published an
intent at t-2 -- or, at the first tick after tick 0, every such neighbour, since the world starts
only once every agent is configured. A neighbour that died, or that did not publish at t-2 (it is
new, it missed a tick), is not waited for, so a failure costs at most one bounded wait and never a
deadlock. Intents wait in Zenoh's ring (a pulled subscription) and are taken by the worker
just before each decision, and every few ms while it waits for one.
In the real-time clock (``AgentConfig.clock.clock == "realtime"``) the agent does not wait, and when percepts queue
up behind a slow solve it skips to the newest one.
"""
from __future__ import annotations

import dataclasses
import logging
import secrets
import sys
import threading
import time
from collections import deque
from pathlib import Path

from agent.node import AgentNode
from bus_schemas import codec, keys
from bus_schemas import messages as msg
from bus_schemas.logics import LogicError
from bus_schemas.messages import ack_detail
from bus_schemas.security import CredentialsError, aircraft_in
from bus_schemas.vocabulary import NO_LOGIC
from bus_schemas.zenoh_bus import ZenohBus

log = logging.getLogger("daa.agent")

CONFIG_RETRY_S = 5.0
MAX_PENDING_INTENTS = 1000
# Intents Zenoh keeps for the worker before the oldest is dropped (ours): about 20 ticks of 50
# neighbours, some 5 MB; an agent drains them before every decision
INTENT_RING = 1024
IDLE_DRAIN_S = 0.5  # s an idle worker waits before it takes the intents waiting anyway (ours)
INTENT_POLL_S = 0.002  # s between looks at the ring while a lock-step decision waits for an intent (ours)
# Percepts (and, separately, other messages) waiting for the decision thread before the oldest is
# dropped (ours): in lock-step one percept is ever waiting; in real time the worker skips to the
# newest anyway.
MAX_QUEUED = 16
DEFAULT_INTENT_WAIT_S = 5.0
DEFAULT_REJOIN_TIMEOUT_S = 60.0  # s an agent waits for a lost world to come back before it exits (ours)
DUPLICATE_AFTER_S = 3.0  # s of percepts without a config before an agent concludes another has its aircraft
AUTOPILOT_CONNECT_S = 20.0  # s to wait for the autopilot's heartbeat and first fix


def new_session() -> str:
    """A random id for this agent process (its commands carry it; the world answers a join by it)."""
    return secrets.token_hex(8)


JOIN_ASK_EVERY_S = 1.0  # s between JoinRequests while the world has not answered (ours)


def ask_for_aircraft(bus, run: str, session: str, timeout_s: float) -> msg.Assignment | None:
    """``--id auto`` without credentials: ask the world which aircraft to fly. Returns its answer
    (``ac_id`` None: every aircraft has an agent), or None if the world did not answer in time.
    The caller declares its claimant token (``keys.claimant``) first and holds it until it is
    configured: the world hands out an aircraft only to a live claimant, and frees the claim of one
    that is gone."""
    got: list[msg.Assignment] = []
    answered = threading.Event()
    stats = codec.DecodeStats()

    def on_answer(key: str, payload: bytes) -> None:
        a = codec.safe_decode(payload, msg.Assignment, stats, log, key=key)
        if a is not None and a.session == session and a.run == run and not answered.is_set():
            got.append(a)
            answered.set()

    sub = bus.subscribe(keys.assignment(run, session), on_answer)
    try:
        t_end = time.monotonic() + timeout_s
        request = codec.encode(msg.JoinRequest(run, session))
        while not answered.is_set() and time.monotonic() < t_end:
            bus.publish(keys.join(run), request)
            answered.wait(min(JOIN_ASK_EVERY_S, max(0.0, t_end - time.monotonic())))
    finally:
        sub.undeclare()
    return got[0] if got else None


def id_from_credentials(folder: Path) -> int:
    """``--id auto --secure DIR``: the one aircraft whose certificate is in DIR (the world's access
    control binds the aircraft to that certificate, so it is the only one this agent can fly)."""
    ids = aircraft_in(folder)
    if len(ids) != 1:
        raise CredentialsError(f"--id auto takes the aircraft from the one aircraft-N.pem in {folder}, found "
                               + (", ".join(f"aircraft-{i}.pem" for i in ids) if ids else "none")
                               + ": give --id N")
    return ids[0]


class _Dispatch:
    """The bus handed to ``AgentNode``: its callbacks are queued for the worker thread, except the
    neighbours' intents, which wait in Zenoh's ring (a pulled subscription) until the worker takes
    them before each decision (``DistributedAgentNode._take_intents``)."""

    def __init__(self, bus, agent: DistributedAgentNode, run: str, ac_id: int):
        self.bus, self.agent = bus, agent
        self.direct = keys.intent_all(run)
        self.percept_key = keys.percept(run, ac_id)

    def publish(self, key: str, payload: bytes) -> None:
        self.bus.publish(key, payload)

    def subscribe(self, key_expr: str, callback, *, inline: bool = False):
        if key_expr == self.direct:  # pulled: no Python on Zenoh's threads for 50 intents a tick (ZenohBus)
            h = self.bus.subscribe_pull(key_expr, INTENT_RING)
            self.agent._intents_in, self.agent._intent_cb = h, callback
            return h
        if key_expr == self.percept_key:  # decoded here, so garbage never queues as "the newest percept";
            # inline: straight from Zenoh's thread to the worker, one hand-off per tick instead of two
            return self.bus.subscribe(key_expr, lambda k, p: self.agent._enqueue_percept(p), inline=True)
        return self.bus.subscribe(key_expr, lambda k, p: self.agent._enqueue(callback, k, p, False))

    def close(self) -> None:  # the real bus is closed by its owner
        pass


class DistributedAgentNode(AgentNode):
    """An ``AgentNode`` that decides on a worker thread and keeps lock-step ordering (module doc)."""

    def __init__(self, bus: ZenohBus, run: str, ac_id: int, autopilot_url: str | None = None,
                 rejoin_timeout_s: float = DEFAULT_REJOIN_TIMEOUT_S, mavlink_key: bytes | None = None,
                 session: str | None = None, logic: tuple[str, str, dict] | None = None):
        """``logic``: (logic, policy, settings) this agent flies instead of the world's configured one
        (``daa-agent --logic``), for an equipped aircraft only; the world records which it flew."""
        self.raw_bus = bus
        self.own_logic = logic
        self._world_logic = None
        self.refused: dict[int, set[str]] = {}  # neighbour -> sessions the world refused for it
        self.percepts_seen = threading.Event()  # a percept came: the world took this agent's acknowledgement
        self.building: str | None = None  # the logic being built, while it is
        # this process, in its commands: the world keeps one agent per aircraft
        self.session = session or new_session()
        self._unconfigured_since: float | None = None
        self.autopilot_url = autopilot_url
        self.mavlink_key = mavlink_key  # MAVLink 2 signing secret shared with the autopilot, or None
        self.autopilot = None  # agent.autopilot.AutopilotLink, once configured
        self._autopilot_up = True
        self._own_intent_key = keys.intent(run, ac_id)
        self._cv = threading.Condition()
        self._handling = threading.Lock()  # held while the worker handles a message
        self._queue: deque = deque()
        self._state_seq = 0
        self._pending: list[msg.Intent] = []
        self._intents_in = None  # the pulled intent subscription (_Dispatch), while the logic reads intents
        self._intent_cb = None
        self._seen: dict[int, deque] = {}
        self._alive: set[int] = set()
        self._prev: list[float] = []
        self._stopping = False
        self.clock = "lockstep"
        self.intent_wait_s = DEFAULT_INTENT_WAIT_S
        self.configured = threading.Event()
        self.resent = 0  # ticks answered again (the world published their percept again)
        # a config for this aircraft has reached the worker (set before its logic is built): the token
        # is declared again only while none has, never while a slow build is under way (agent.main)
        self.config_arrived = threading.Event()
        self.stop = threading.Event()
        self.stop_reason = ""
        self._world_seen = False
        self.rejoin_timeout_s = rejoin_timeout_s
        self._world_lost_at: float | None = None  # monotonic time the world's token went, while it is gone
        self._config: msg.AgentConfig | None = None  # the config the logic was built from
        self.intent_waits = {"n": 0, "timeouts": 0, "total_s": 0.0}
        self.skipped_states = 0
        self.dropped_queued = 0
        self.decisions = 0
        self.recorder = None  # agent.recording.AgentRecorder of --record, or None
        self._recorded = None  # the last decision recorded (a failed decision leaves it in place)
        super().__init__(_Dispatch(bus, self, run, ac_id), run, ac_id)
        self._worker = threading.Thread(target=self._work, name=f"agent-{ac_id}-decide", daemon=True)
        self._worker.start()
        self._extra = [
            bus.subscribe_liveliness(keys.alive_all(run), self._on_alive, history=True),
            bus.subscribe_liveliness(keys.world_alive(run), self._on_world_alive, history=True),
            bus.subscribe(keys.control(run), self._on_control),
            bus.subscribe(keys.events(run), self._on_world_event),
        ]

    # -- Zenoh threads -------------------------------------------------------------------------------
    def _enqueue(self, callback, key: str, payload, is_percept: bool) -> None:
        with self._cv:
            same = [i for i, item in enumerate(self._queue) if bool(item[3]) == is_percept]
            if len(same) >= MAX_QUEUED:  # bounded: the oldest of its kind goes
                del self._queue[same[0]]
                self.dropped_queued += 1
                if self.dropped_queued <= 5 or self.dropped_queued % 1000 == 0:
                    log.warning("aircraft %d: %d queued messages dropped (more than %d waiting)",
                                self.ac_id, self.dropped_queued, MAX_QUEUED)
            seq = 0
            if is_percept:
                self._state_seq += 1
                seq = self._state_seq
            self._queue.append((callback, key, payload, seq))
            self._cv.notify_all()

    def _enqueue_percept(self, payload: bytes) -> None:
        p = self._take_percept(payload)
        if p is None:
            return
        if self.core is None and self._unconfigured_since is None:
            self._unconfigured_since = time.monotonic()  # the run goes on without us: see duplicate_suspected
        self.percepts_seen.set()  # the world has it: no more acknowledgements needed (agent.main)
        if p.session and p.session != self.session:  # the world flies this aircraft with another agent
            self.stats.record("Percept.session: another agent flies this aircraft")
            if self.core is not None and not self.stop.is_set():
                print(f"error: aircraft {self.ac_id} already has an agent (session {p.session}): this one stops",
                      file=sys.stderr)
                self._finish("refused")
            return
        # decided on the worker, never here: a decision publishes (intent, command), and a publication
        # with CongestionControl.BLOCK from Zenoh's own thread can stall the link until Zenoh closes
        # it (wait_before_close, 5 s) and drops what was in flight (eclipse-zenoh/zenoh#1876; its
        # maintainers advise against any blocking call in a callback). Seen as a route follower's
        # intent and command of one tick lost in lock-step runs (1 in 4 CI runs of
        # test_a_second_agent_for_an_aircraft_is_refused_and_the_first_keeps_it).
        self._enqueue(self._decide_queued, "", p, True)

    def duplicate_suspected(self) -> bool:
        """Percepts for this aircraft for DUPLICATE_AFTER_S and still no config: the world configured
        another agent for it (Zenoh merges the two liveliness tokens, so the world sees one)."""
        t = self._unconfigured_since
        return self.core is None and t is not None and time.monotonic() - t > DUPLICATE_AFTER_S

    def _decide_queued(self, key: str, p: msg.Percept) -> None:
        if self.core is not None:
            self.decide(p)

    def _on_intent(self, key: str, payload: bytes) -> None:
        if key == self._own_intent_key:
            return  # its own intent, echoed back: not worth a decode
        if self.core is not None and not self.core.reads_intents:
            return  # a route follower, ACAS Xu, an unequipped aircraft: it reads no intent
        it = self._decode(payload, msg.Intent)
        if it is None or it.ac_id == self.ac_id:
            return
        if keys.parse_ac(key) != it.ac_id:  # bound to its key (what the transport's access control proves)
            self.stats.record("Intent.ac_id: not the aircraft of its key")
            return
        cfg = self._config
        if cfg is not None and it.epoch != cfg.epoch:
            self.stats.record("Intent.epoch: another run")  # a neighbour still in an earlier world's run
            return
        with self._cv:
            if it.session in self.refused.get(it.ac_id, ()):
                self.stats.record("Intent.session: a refused second agent")
                return
            self._seen.setdefault(it.ac_id, deque(maxlen=8)).append(it.t)
            self._pending.append(it)
            if len(self._pending) > MAX_PENDING_INTENTS:
                del self._pending[:-MAX_PENDING_INTENTS]
            self._cv.notify_all()

    def _on_alive(self, key: str, alive: bool) -> None:
        ac = keys.parse_ac(key)
        if ac is None or ac == self.ac_id:
            return
        with self._cv:
            (self._alive.add if alive else self._alive.discard)(ac)
            self._cv.notify_all()

    def _on_world_alive(self, key: str, alive: bool) -> None:
        if alive:
            if self._world_lost_at is not None:
                log.warning("aircraft %d: the world is back after %.1f s", self.ac_id,
                            time.monotonic() - self._world_lost_at)
            self._world_lost_at = None
            self._world_seen = True
        elif self._world_seen and self._world_lost_at is None:
            # a partition and a dead world look the same from here: wait for it to come back (Zenoh
            # reconnects with bounded backoff, ZenohBus's connect retry), up to rejoin_timeout_s
            self._world_lost_at = time.monotonic()
            if self.rejoin_timeout_s <= 0:
                self._finish("world lost")
            else:
                log.warning("aircraft %d: world lost; waiting up to %g s for it to come back", self.ac_id,
                            self.rejoin_timeout_s)

    def world_lost_for(self) -> float:
        """Seconds since the world's token went (0 while the world is there)."""
        t = self._world_lost_at
        return 0.0 if t is None else time.monotonic() - t

    def _on_world_event(self, key: str, payload: bytes) -> None:
        ev = codec.safe_decode(payload, msg.Event, None, log, key=key)
        if ev is None or ev.kind != "agent_refused" or ev.ac_id is None or not ev.detail.startswith("session="):
            return
        session = ev.detail.removeprefix("session=")
        if ev.ac_id == self.ac_id and session == self.session:
            print(f"error: aircraft {self.ac_id} already has an agent: the world refused this one", file=sys.stderr)
            self._finish("refused")
        elif ev.ac_id != self.ac_id:
            with self._cv:  # a refused second agent of a neighbour: its intents are not that aircraft's
                self.refused.setdefault(ev.ac_id, set()).add(session)

    def _on_control(self, key: str, payload: bytes) -> None:
        rc = codec.safe_decode(payload, msg.RunControl, self.stats, log, key=key)
        if rc is None or rc.kind not in ("stop", "abort"):
            return
        if self._config is not None and rc.epoch != self._config.epoch:
            self.stats.record("RunControl.epoch: another run")  # an earlier world's late stop
            return
        # acknowledged (the world repeats its stop until every live agent has), then the agent ends
        self.bus.publish(keys.agent_events(self.run, self.ac_id), codec.encode(msg.Event(
            self.run, 0.0, "agent_stopped", self.ac_id, rc.kind)))
        self._finish(rc.kind)

    def _finish(self, reason: str) -> None:
        if not self.stop.is_set():
            self.stop_reason = reason
            log.info("aircraft %d: %s", self.ac_id, reason)
            self.stop.set()

    # -- worker thread -----------------------------------------------------------------------------
    def _work(self) -> None:
        while True:
            with self._cv:
                if not self._queue and not self._stopping:
                    self._cv.wait(IDLE_DRAIN_S)
                if self._stopping:
                    return
                item = self._queue.popleft() if self._queue else None
            if item is None:  # idle: the intents waiting are looked at (a corrupt one counted) all the same
                try:
                    self._take_intents()
                except Exception:
                    log.exception("aircraft %d: taking the neighbours' intents failed", self.ac_id)
                continue
            callback, key, payload, seq = item
            if seq and self.clock == "realtime" and seq < self._state_seq:
                self.skipped_states += 1  # a newer percept is queued: decide on that one
                continue
            try:
                with self._handling:
                    callback(key, payload)
            except Exception:
                log.exception("aircraft %d: handler failed on %s", self.ac_id, key)

    def _on_config(self, key: str, payload: bytes) -> None:
        cfg = self._decode(payload, msg.AgentConfig)  # counted when refused
        if cfg is None or cfg.ac_id != self.ac_id:
            return
        self.config_arrived.set()
        if self.core is not None and cfg == self._config:
            # the same config again: the world lost this agent (a partition) and found it; the logic
            # goes on with its memory (plans, passing sides, queued commands), and says it is ready
            self._ack_config()
            log.info("aircraft %d: config received again: rejoined", self.ac_id)
            return
        if self._config is not None and cfg.epoch == self._config.epoch:
            # the world never changes a config within a run: another process claims to be the world
            # (possible only without --secure); the agent keeps flying what it was configured with
            log.error("aircraft %d: a different config within the run (epoch %d): refused", self.ac_id, cfg.epoch)
            self.bus.publish(keys.agent_events(self.run, self.ac_id), codec.encode(msg.Event(
                self.run, 0.0, "config_conflict", self.ac_id, f"a different config within epoch {cfg.epoch}; refused")))
            return
        if self._config is not None:  # a new start of the world: a new run, flown afresh
            log.warning("aircraft %d: the world started again (epoch %d -> %d): a new logic, no old plans",
                        self.ac_id, self._config.epoch, cfg.epoch)
            with self._cv:
                self._pending, self._seen, self._prev = [], {}, []
                self.refused = {}
        self.building = cfg.logic
        self.building_again()
        old = self.core
        try:
            super()._on_config(key, payload)
        finally:
            self.building = None
        if self.failure is not None and self.core is None:
            print(f"error: {self.failure}", file=sys.stderr)
            self._finish("logic failed")  # exit 1; the world does not see it join and fails the run
            return
        if self.core is None or self.core is old:
            return
        cfg = self.core.cfg
        if self.autopilot_url is not None:
            err = self._connect_autopilot(cfg.origin)
            if err:
                self.core, self.failure = None, f"aircraft {self.ac_id}: {err}"
                print(f"error: {self.failure}", file=sys.stderr)
                self._finish("logic failed")  # exit 1; the world does not see it join
                return
        self.clock = cfg.clock.clock if cfg.clock is not None else "lockstep"
        self.intent_wait_s = cfg.clock.intent_wait_s if cfg.clock is not None else DEFAULT_INTENT_WAIT_S
        self._prev = []
        self._config = dataclasses.replace(cfg, logic=self._world_logic[0], policy=self._world_logic[1],
                                           settings=self._world_logic[2]) if self.own_logic else cfg
        self._ack_config()
        self.configured.set()
        log.info("aircraft %d: configured (logic %s, clock %s)", self.ac_id, self.core.cfg.logic, self.clock)

    def adapt_config(self, cfg: msg.AgentConfig) -> msg.AgentConfig:
        if self.own_logic is None:
            return cfg
        if not cfg.equipped or cfg.logic == NO_LOGIC:
            raise LogicError(f"the run flies aircraft {cfg.ac_id} without DAA (unequipped): --logic "
                             f"{self.own_logic[0]} cannot equip it (the world tells it no observations)")
        logic, policy, settings = self.own_logic
        self._world_logic = (cfg.logic, cfg.policy, cfg.settings)  # what the world sent, for a rejoin's match
        return dataclasses.replace(cfg, logic=logic, policy=policy, settings=settings)

    def building_again(self) -> None:
        """Tell the world this agent is building its logic (again each second while it does, from
        agent.main: a first put may be dropped before the client knows the world's subscriber)."""
        logic = self.building
        if logic is not None:
            self.bus.publish(keys.agent_events(self.run, self.ac_id), codec.encode(msg.Event(
                self.run, 0.0, "agent_building", self.ac_id, f"logic {logic}")))

    def ack_again(self) -> None:
        """The acknowledgement once more, while no percept has come: an acknowledgement put before
        the client learned of the world's subscriber is dropped by Zenoh at the publisher, and the
        world would wait for it until its join timeout."""
        if self.core is not None and self.configured.is_set() and not self.percepts_seen.is_set():
            self._ack_config()

    def _ack_config(self) -> None:
        self.percepts_seen.clear()  # acknowledged again (agent.main) until this world's first percept
        # the logic it flies travels in the acknowledgement: the world records it (it may be the agent's own)
        # and the session: the world takes this aircraft's commands from that session alone
        logic = self.core.cfg.logic if self.core is not None else "?"
        self.bus.publish(keys.agent_events(self.run, self.ac_id), codec.encode(
            msg.Event(self.run, 0.0, "agent_joined", self.ac_id, ack_detail(logic, self.session))))

    # -- the autopilot (--autopilot URL) --------------------------------------------------------------
    def _connect_autopilot(self, o: msg.GeoOrigin | None) -> str | None:
        """Connect to the autopilot and put it in GUIDED; the reason on failure."""
        from agent.autopilot import AutopilotLink, Origin

        if o is None:
            return "--autopilot given, but the world sent no frame origin: is this aircraft on dynamics 'sitl'?"
        origin = Origin(o.lat_deg, o.lon_deg, o.alt_m)
        try:
            link = AutopilotLink(self.autopilot_url, origin, signing_key=self.mavlink_key)
            if self.mavlink_key is not None:
                log.info("aircraft %d: MAVLink 2 signing on the autopilot link", self.ac_id)
        except Exception as err:  # a bad URL, a port in use
            return f"cannot open the autopilot link {self.autopilot_url}: {err}"
        if not link.connect(AUTOPILOT_CONNECT_S):
            link.close()
            return f"no heartbeat from the autopilot at {self.autopilot_url} within {AUTOPILOT_CONNECT_S:g} s"
        if not link.wait_fix(AUTOPILOT_CONNECT_S):
            link.close()
            return f"the autopilot at {self.autopilot_url} sent no position within {AUTOPILOT_CONNECT_S:g} s"
        if not link.set_guided():
            link.close()
            return f"the autopilot at {self.autopilot_url} refused GUIDED (acks {link.acks})"
        self.autopilot = link
        log.info("aircraft %d: autopilot at %s in GUIDED", self.ac_id, self.autopilot_url)
        return None

    def own_state(self, p: msg.Percept) -> msg.AircraftState:
        ap = self.autopilot
        if ap is None:
            return p.state
        ap.poll()
        up = ap.link_ok()
        if up != self._autopilot_up:
            self._autopilot_up = up
            kind = "autopilot_back" if up else "autopilot_lost"
            log.warning("aircraft %d: %s at t=%.1f", self.ac_id, kind, p.t)
            self.bus.publish(keys.agent_events(self.run, self.ac_id), codec.encode(
                msg.Event(self.run, p.t, kind, self.ac_id, f"autopilot {self.autopilot_url}")))
        f = ap.fix
        if not up or f is None:
            return p.state  # no navigation from the autopilot: the world's state (its command is withheld)
        # the estimator: position, course and speed from the autopilot's telemetry, in the run's frame
        return msg.AircraftState(p.run, p.ac_id, p.t, f.x, f.y, p.state.z, f.sigma, max(f.speed, 1.0),
                                 p.state.turn_rate)

    def actuate(self, cmd: msg.Command) -> msg.Command:
        cmd = dataclasses.replace(cmd, session=self.session)
        ap = self.autopilot
        if ap is None:
            return cmd
        if ap.command_turn_rate(cmd.turn_rate):
            return cmd
        return dataclasses.replace(cmd, status=f"{msg.AUTOPILOT_LOST}: {cmd.status}"[:64])

    def decide(self, p: msg.Percept) -> None:
        if self._stopping:
            return
        last = self.last_sent
        if self.clock == "lockstep" and last is not None and (last[0], last[1]) == (p.epoch, p.t):
            # the world published this tick's percept again: our answer did not reach it (Zenoh can
            # lose a message in flight when another session's link dies; world.session.RESEND_AFTER_S).
            # The same intent and command again, not a second decision: the logic has moved on
            self.resent += 1
            for key, data in last[2]:
                self.bus.publish(key, data)
            return
        self._take_intents()
        if self.clock == "lockstep" and self.core is not None and self.core.reads_intents:
            self._await_intents(p)  # the neighbours' plans of the last tick: the in-process run's decision
        with self._cv:
            items, self._pending = self._pending, []
        for it in items:
            self.core.on_intent(it)
        super().decide(p)
        self._prev = (self._prev + [p.t])[-2:]
        self.decisions += 1
        d = self.core.last_decision if self.core is not None else None
        if self.recorder is not None and d is not None and d is not self._recorded:
            self._recorded = d
            self.recorder.log_decision(p.t, d)

    def _take_intents(self) -> None:
        """Record the neighbours' intents waiting in the pulled subscription (worker thread)."""
        h, cb = self._intents_in, self._intent_cb
        if h is not None and cb is not None:
            for key, payload in h.drain():
                cb(key, payload)

    def _await_intents(self, p: msg.Percept) -> None:
        if not self._prev:
            return
        t, t1 = p.t, self._prev[-1]
        reported = {o.target for o in p.observations}  # neighbours the world reports at t
        with self._cv:
            if len(self._prev) >= 2:
                t2 = self._prev[-2]
                expected = {j for j in self._alive & reported if t2 in self._seen.get(j, ())}
            elif t1 == 0.0:
                expected = self._alive & reported
            else:
                return
            t0 = time.monotonic()
            t_end = t0 + self.intent_wait_s
            while True:
                waiting = {j for j in expected & self._alive if t1 not in self._seen.get(j, ())}
                left = t_end - time.monotonic()
                if not waiting or self._stopping:
                    break
                if left <= 0:
                    self.intent_waits["timeouts"] += 1
                    log.warning("aircraft %d: t=%.1f: no intent of t=%.1f from %s after %.1f s",
                                self.ac_id, t, t1, sorted(waiting), self.intent_wait_s)
                    break
                self._cv.wait(min(left, INTENT_POLL_S))
                self._take_intents()
            self.intent_waits["n"] += 1
            self.intent_waits["total_s"] += time.monotonic() - t0

    def close(self) -> None:
        with self._cv:
            self._stopping = True
            self._cv.notify_all()
        for h in self._extra:
            h.undeclare()
        super().close()
        self._worker.join(timeout=5.0)
