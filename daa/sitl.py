"""In-process SITL aircraft: the world's ``ExternalDynamics`` for ``dynamics = "sitl"``.

Composition (this module imports both sides, like ``daa.runner``): per aircraft, a
``world.sitl.FixedWingSim`` (JSBSim) behind its ``GuidedEndpoint``, and the agent-side
``agent.autopilot.AutopilotLink`` talking to it over MAVLink 2 on a loopback UDP port, in GUIDED
mode. Each world step, the turn rate the aircraft's delay line releases goes to the autopilot as
the adapter sends it (``command_turn_rate``: heading target + acceleration limit); the vehicle then
flies the step, its endpoint and the adapter exchanging telemetry every ``SERVICE_S``; the world
takes the vehicle's true position (geodetic -> ENU with pymap3d), course and ground speed.

Single-threaded and on the simulated clock (the adapter's link timeout counts simulated seconds),
so a run is repeatable. A handshake that fails, or an autopilot lost mid-run, raises: a run never
goes on with an aircraft nobody flies.
"""
from __future__ import annotations

import socket

from agent.autopilot import AutopilotLink, Origin
from daa.errors import RunFailed
from world.scenario import AircraftSpec, Scenario
from world.sitl.frame import enu_truth, start_geodetic
from world.sitl.mavlink_server import GuidedEndpoint
from world.sitl.vehicle import DEFAULT_MODEL, FixedWingSim

SERVICE_S = 0.05  # s between endpoint/adapter exchanges inside a step (telemetry runs at 10 Hz)
HANDSHAKE_S = 10.0  # simulated seconds allowed for the heartbeat and the switch to GUIDED


class SitlFailed(RunFailed):
    """A SITL aircraft could not be flown (not built, handshake refused, autopilot lost): the run
    fails, as for a logic that cannot be built; it never goes on as if the aircraft were flown."""


class SitlAircraft:
    def __init__(self, spec: AircraftSpec, origin: Origin, model: str = DEFAULT_MODEL):
        self.id = spec.id
        self.origin = origin
        lat, lon, course = start_geodetic(spec.x_m, spec.y_m, spec.z, spec.sigma, origin)
        self.vehicle = FixedWingSim(lat, lon, spec.z, course, spec.speed, model=model)
        port = _free_udp_port()
        self.link = AutopilotLink(f"udpin:127.0.0.1:{port}", origin, clock=lambda: self.vehicle.t)
        self.endpoint = GuidedEndpoint(f"udpout:127.0.0.1:{port}", self.vehicle, system_id=min(255, max(1, spec.id)))
        try:
            if not self.link.connect(HANDSHAKE_S, self._service):
                raise SitlFailed(f"aircraft {spec.id}: no heartbeat from its SITL autopilot")
            if not self.link.wait_fix(HANDSHAKE_S, self._service):
                raise SitlFailed(f"aircraft {spec.id}: no position from its SITL autopilot")
            if not self.link.set_guided(HANDSHAKE_S, self._service, hold=True):
                raise SitlFailed(f"aircraft {spec.id}: the autopilot refused GUIDED (acks {self.link.acks})")
        except Exception:
            self.close()
            raise

    def _service(self) -> None:
        self.vehicle.step(SERVICE_S)
        self.endpoint.service(self.vehicle.t)

    def advance(self, turn_rate: float, dt: float) -> tuple[float, float, float, float, float]:
        if not self.link.command_turn_rate(turn_rate):
            raise SitlFailed(f"aircraft {self.id}: guidance not accepted at t={self.vehicle.t:.1f} s "
                             f"(link {'up' if self.link.link_ok() else 'lost'}, mode {self.link.mode})")
        t_end = self.vehicle.t + dt
        while self.vehicle.t < t_end - 1e-9:
            self._service()
            self.link.poll()
        return enu_truth(self.vehicle, self.origin)

    def close(self) -> None:
        for c in (self.link, self.endpoint):
            try:
                c.close()
            except Exception:
                pass


def external_dynamics(scenario: Scenario) -> dict[int, SitlAircraft]:
    """A SITL aircraft for each ``dynamics = "sitl"`` aircraft of the scenario (none otherwise)."""
    sitl = [a for a in scenario.aircraft if a.dynamics == "sitl"]
    if not sitl:
        return {}
    o = scenario.origin
    origin = Origin(o.lat_deg, o.lon_deg, o.alt_m)
    out: dict[int, SitlAircraft] = {}
    try:
        for a in sitl:
            try:
                out[a.id] = SitlAircraft(a, origin)
            except (ValueError, RuntimeError, OSError) as err:  # JSBSim refused, no port, no handshake
                if isinstance(err, SitlFailed):
                    raise
                raise SitlFailed(f"aircraft {a.id}: its SITL aircraft cannot be built: {err}") from err
    except Exception:
        for s in out.values():
            s.close()
        raise
    return out


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
