"""A SITL aircraft flown by its own ``daa-sitl`` process, stepped by ``daa-world`` over Zenoh.

The process (``daa-sitl --id N --world tcp/HOST:7447``) is the truth of aircraft N: its JSBSim
vehicle and the GUIDED endpoint that the aircraft's agent flies over MAVLink live there, not in the
world. Protocol (keys ``daa/{run}/sitl/{N}/...``, messages in ``bus_schemas.messages``):

1. the process declares its liveliness token ``sitl/N/alive``; the world answers with a
   ``SitlConfig`` (start in ENU, the frame's origin, the response delay the world drew, the model);
2. the process builds its vehicle and endpoint and publishes its truth at t = 0 (``SitlState``):
   it is ready, and only then does the world send aircraft N's agent its config (the agent's
   adapter needs the autopilot's heartbeat to configure);
3. each tick the world publishes ``SitlStep(t, dt, expected_guidance)``; the process waits (at most
   ``hosted.GUIDANCE_WAIT_S``) until its autopilot has accepted that many guidance commands, flies
   dt and publishes its truth at t + dt, which the world takes as the aircraft's state. The state
   key is the world's only: no agent subscribes to it (agents learn of the aircraft through the
   world's percepts, noise applied).

A process that does not answer a step within ``STEP_TIMEOUT_S`` fails the run (the world cannot
know where its aircraft is: there is no honest fallback for the truth). ``RemoteSitl`` is the
world's side (an ``ExternalDynamics``), ``serve`` the process's.
"""
from __future__ import annotations

import logging
import math
import queue
import threading
import time
from types import SimpleNamespace

from bus_schemas import codec, keys
from bus_schemas import messages as msg

log = logging.getLogger("daa.sitl")

STEP_TIMEOUT_S = 10.0  # wall s the world waits for a daa-sitl's state after a step (ours: one step is ~50 ms)
WORLD_LOST_S = 5.0  # wall s a daa-sitl process waits for a lost world before it exits with code 1 (ours)


class RemoteSitl:
    """The world's handle on aircraft ``spec.id``'s ``daa-sitl`` process (see the module docstring)."""

    def __init__(self, bus, run: str, spec, origin, model: str, step_timeout_s: float = STEP_TIMEOUT_S):
        self.bus, self.run, self.id = bus, run, spec.id
        self.spec, self.origin, self.model = spec, origin, model
        self.step_timeout_s = float(step_timeout_s)
        self.url = "its daa-sitl process"
        self.delay_s = 0.0  # set by the world once it has drawn the aircraft's delay
        self.expected = 0  # guidance commands the autopilot must have accepted before the next step
        self.t = 0.0
        self.state: msg.SitlState | None = None
        self.ready = threading.Event()
        self.on_ready = None  # called with the aircraft id when the process first reports ready
        self.stats = codec.DecodeStats()
        self.truth_conflicts = 0  # states of one t that disagree: a second process for the aircraft
        self._cv = threading.Condition()
        self._sub = bus.subscribe(keys.sitl_state(run, spec.id), self._on_state)

    def config(self) -> msg.SitlConfig:
        s, o = self.spec, self.origin
        return msg.SitlConfig(self.run, s.id, s.x_m, s.y_m, s.z, s.sigma, s.speed, o.lat_deg, o.lon_deg, o.alt_m,
                              float(self.delay_s), self.model)

    def send_config(self) -> None:
        self.bus.publish(keys.sitl_config(self.run, self.id), codec.encode(self.config()))

    def _on_state(self, key: str, payload: bytes) -> None:
        st = codec.safe_decode(payload, msg.SitlState, self.stats, log, key=key)
        if st is None or st.run != self.run or st.ac_id != self.id:
            return
        with self._cv:
            old = self.state
            if old is not None and st.t == old.t and (st.x, st.y, st.z, st.sigma, st.speed) != \
                    (old.x, old.y, old.z, old.sigma, old.speed):
                # two truths of one aircraft at one time: two processes claim it (possible only without
                # --secure, where any process may publish its state); the run is degraded, not trusted
                self.truth_conflicts += 1
                log.error("aircraft %d: two different truths at t=%g (a second daa-sitl process?)", self.id, st.t)
            if old is None or st.t >= old.t:
                self.state = st
            self._cv.notify_all()
        if st.t == 0.0 and not self.ready.is_set():
            self.ready.set()
            if self.on_ready is not None:
                self.on_ready(self.id)

    def advance(self, turn_rate: float, dt: float) -> tuple[float, float, float, float, float]:
        """The truth at t + dt, from the process (the turn rate is not used: the vehicle flies the
        guidance its autopilot received over MAVLink, delayed there as the world's delay line would)."""
        t_next = self.t + dt
        self.bus.publish(keys.sitl_step(self.run, self.id),
                         codec.encode(msg.SitlStep(self.run, self.id, self.t, float(dt), int(self.expected))))
        deadline = time.monotonic() + self.step_timeout_s
        with self._cv:
            while self.state is None or self.state.t < t_next - 1e-9:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise RuntimeError(f"aircraft {self.id}: its daa-sitl process did not answer the step at "
                                       f"t={self.t:g} s within {self.step_timeout_s:g} s: the aircraft's truth is lost")
                self._cv.wait(left)
            st = self.state
        self.t = t_next
        if st.guidance_received < self.expected:  # flown on its last target: do not wait for it again
            self.expected = st.guidance_received
        return st.x, st.y, st.z, st.sigma, st.speed

    @property
    def guidance_missed(self) -> int:
        return 0 if self.state is None else self.state.guidance_missed

    def report(self) -> dict:
        st = self.state
        return {"mavlink": self.url, "process": True, "guidance_received": 0 if st is None else st.guidance_received,
                "guidance_missed": self.guidance_missed, "acks": 0 if st is None else st.acks,
                "truth_conflicts": self.truth_conflicts}

    def idle(self) -> None:  # the process keeps its own endpoint answering
        pass

    def close(self) -> None:
        self._sub.undeclare()


def serve(bus, run: str, ac_id: int, mavlink_url: str, stop: threading.Event, signing_key: bytes | None = None,
          world_lost_s: float = WORLD_LOST_S) -> int:
    """The ``daa-sitl --world`` process: fly aircraft ``ac_id`` on the world's steps until the world
    stops the run (exit code 0), goes away (1) or ``stop`` is set (0)."""
    from world.sitl.hosted import HostedSitl

    inbox: queue.Queue = queue.Queue(maxsize=64)
    world_gone_at: list[float | None] = [None]
    stats = codec.DecodeStats()

    def put(kind, key, payload):
        try:
            inbox.put_nowait((kind, key, payload))
        except queue.Full:  # the world sends one step at a time; anything more is not the world's
            stats.record("queue full: dropped")

    def on_world(key: str, alive: bool) -> None:
        world_gone_at[0] = None if alive else time.monotonic()

    subs = [bus.subscribe(keys.sitl_config(run, ac_id), lambda k, p: put("config", k, p)),
            bus.subscribe(keys.sitl_step(run, ac_id), lambda k, p: put("step", k, p)),
            bus.subscribe(keys.control(run), lambda k, p: put("control", k, p)),
            bus.subscribe_liveliness(keys.world_alive(run), on_world, history=True)]
    token = bus.declare_token(keys.sitl_alive(run, ac_id))
    sim: HostedSitl | None = None
    cfg: msg.SitlConfig | None = None
    steps = 0

    def publish_state(t: float, truth) -> None:
        x, y, z, sigma, speed = truth
        bus.publish(keys.sitl_state(run, ac_id), codec.encode(msg.SitlState(
            run, ac_id, t, x, y, z, sigma, speed, sim.endpoint.guidance, sim.guidance_missed, len(sim.endpoint.acks))))

    try:
        while not stop.is_set():
            gone = world_gone_at[0]
            if gone is not None and time.monotonic() - gone > world_lost_s:
                log.error("aircraft %d: the world is gone", ac_id)
                return 1
            try:
                kind, key, payload = inbox.get(timeout=0.02)
            except queue.Empty:
                if sim is not None:
                    sim.idle()
                continue
            if kind == "control":
                rc = codec.safe_decode(payload, msg.RunControl, stats, log, key=key)
                if rc is not None and rc.kind in ("stop", "abort"):
                    log.info("aircraft %d: run %s after %d steps", ac_id, rc.kind, steps)
                    return 0
            elif kind == "config":
                c = codec.safe_decode(payload, msg.SitlConfig, stats, log, key=key)
                if c is None or c.ac_id != ac_id or c.run != run:
                    continue
                if sim is None:
                    cfg = c
                    spec = SimpleNamespace(id=c.ac_id, x_m=c.x, y_m=c.y, z=c.z, sigma=c.sigma, speed=c.speed)
                    origin = SimpleNamespace(lat_deg=c.origin_lat_deg, lon_deg=c.origin_lon_deg, alt_m=c.origin_alt_m)
                    sim = HostedSitl(spec, origin, mavlink_url, delay_s=c.delay_s, model=c.model,
                                     signing_key=signing_key)
                    log.info("aircraft %d: vehicle %s at (%.0f, %.0f) m, delay %g s; MAVLink %s", ac_id, c.model,
                             c.x, c.y, c.delay_s, mavlink_url)
                elif c != cfg:
                    log.error("aircraft %d: a second, different config: refused", ac_id)
                    continue
                from world.sitl.frame import enu_truth

                publish_state(sim.vehicle.t, enu_truth(sim.vehicle, sim.origin))  # ready (again, if asked)
            elif kind == "step":
                s = codec.safe_decode(payload, msg.SitlStep, stats, log, key=key)
                if s is None or sim is None or s.ac_id != ac_id or s.run != run:
                    continue
                if not math.isclose(s.t, sim.vehicle.t, abs_tol=1e-6):
                    log.error("aircraft %d: step for t=%g but the vehicle is at t=%g: ignored", ac_id, s.t, sim.vehicle.t)
                    continue
                sim.expected = s.expected_guidance
                truth = sim.advance(0.0, s.dt)
                steps += 1
                publish_state(s.t + s.dt, truth)  # the world's time, exactly (the FDM sums 0.05 s steps)
        return 0
    finally:
        token.undeclare()
        for h in subs:
            h.undeclare()
        if sim is not None:
            sim.close()
