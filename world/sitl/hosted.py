"""A SITL aircraft hosted by ``daa-world``: the truth of its aircraft, and the MAVLink autopilot its
``daa-agent --autopilot`` flies (the world's ``ExternalDynamics`` in distributed runs).

The aircraft's JSBSim vehicle and GUIDED endpoint live in the world process, on the world's clock.
The endpoint listens on a UDP port (``udpin:HOST:PORT``). The agent's adapter connects to it,
heartbeating first, and then flies it as it would an ArduPlane. The response delay is applied
between an accepted command and its effect (``GuidedEndpoint(delay_s=...)``), as the world's delay
lines do for the unicycle.

Lock-step. At tick t the agent sends its guidance over MAVLink and then its command over Zenoh, so
by the time the world has every command, the guidance of t has normally been received. Before
stepping, ``advance`` waits for it (the endpoint's count of accepted heading commands must reach
``expected``, which the world raises for each tick that the agent commanded), for at most
``GUIDANCE_WAIT_S``. A guidance that has still not come is counted in ``guidance_missed``, and the
vehicle flies on its last target. Between steps, ``idle()`` keeps the endpoint answering, with
heartbeats on the wall clock.
"""
from __future__ import annotations

import threading
import time

from world.sitl.frame import enu_truth, start_geodetic
from world.sitl.mavlink_server import GuidedEndpoint
from world.sitl.vehicle import DEFAULT_MODEL, FixedWingSim

SERVICE_S = 0.05  # simulated s between endpoint services inside a step (telemetry runs at 10 Hz)
IDLE_TELEMETRY_S = 0.25  # wall s between telemetry while the world waits (>= 4 Hz)
GUIDANCE_WAIT_S = 1.0  # wall s the world waits for a tick's guidance before stepping without it


class HostedSitl:
    def __init__(self, spec, origin, url: str, delay_s: float = 0.0, model: str = DEFAULT_MODEL,
                 signing_key: bytes | None = None):
        self.id, self.origin = spec.id, origin
        lat, lon, course = start_geodetic(spec.x_m, spec.y_m, spec.z, spec.sigma, origin)
        self.vehicle = FixedWingSim(lat, lon, spec.z, course, spec.speed, model=model)
        self.endpoint = GuidedEndpoint(url, self.vehicle, system_id=min(255, max(1, spec.id)), delay_s=delay_s,
                                       signing_key=signing_key)
        self.url = url
        self.expected = 0
        self.guidance_missed = 0
        self.ready = threading.Event()  # as RemoteSitl's: a hosted vehicle is up once built
        self.ready.set()
        self.on_ready = None
        self._idle_tel = 0.0

    @property
    def delay_s(self) -> float:
        """The response delay between an accepted guidance command and its effect (s)."""
        return self.endpoint.delay_s

    @delay_s.setter
    def delay_s(self, value: float) -> None:
        self.endpoint.delay_s = value

    def report(self) -> dict:
        """What the run's results say of this autopilot."""
        return {"mavlink": self.url, "guidance_received": self.endpoint.guidance,
                "guidance_missed": self.guidance_missed, "acks": len(self.endpoint.acks)}

    def idle(self) -> None:
        now = time.monotonic()
        self.endpoint.service(self.vehicle.t, wall=now)
        if now - self._idle_tel >= IDLE_TELEMETRY_S:  # simulated time stands still: repeat the state
            self._idle_tel = now
            self.endpoint.send_telemetry()

    def advance(self, turn_rate: float, dt: float) -> tuple[float, float, float, float, float]:
        t_end = time.monotonic() + GUIDANCE_WAIT_S
        while self.endpoint.guidance < self.expected and time.monotonic() < t_end:
            self.idle()
            time.sleep(0.002)
        if self.endpoint.guidance < self.expected:
            self.guidance_missed += 1
            self.expected = self.endpoint.guidance  # do not wait for it again next tick
        t_stop = self.vehicle.t + dt
        while self.vehicle.t < t_stop - 1e-9:
            self.vehicle.step(SERVICE_S)
            self.endpoint.service(self.vehicle.t, wall=time.monotonic())
        self.endpoint.send_telemetry()  # the state at the tick, before the world tells anyone of it
        return enu_truth(self.vehicle, self.origin)

    def close(self) -> None:
        self.endpoint.close()
