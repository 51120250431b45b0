"""`daa-sitl`: one simulated fixed-wing aircraft (JSBSim) behind ArduPlane's GUIDED MAVLink subset.

    daa-sitl --id 2 --mavlink udpout:127.0.0.1:14550 --lat 47.0 --lon 8.0 --alt-ft 8000 \\
             --heading-deg 90 --speed-kt 120 [--model DHC6] [--speed-factor 1] [--duration 600]

It flies in real time (times ``--speed-factor``), starts in AUTO holding its initial course, sends
heartbeats and telemetry to the MAVLink address, and obeys the GUIDED commands of
``world.sitl.mavlink_server``. The agent's side is ``daa-agent --autopilot URL`` (``agent.autopilot``).
Not done yet (issue 13): stepping in lock-step with ``daa-world`` and publishing its truth to it.

Exit codes: 0 done (duration reached or SIGINT/SIGTERM), 2 bad arguments, 1 a failure.
"""
from __future__ import annotations

import argparse
import logging
import math
import signal
import sys
import threading
import time

from bus_schemas.units import FT, KT

log = logging.getLogger("daa.sitl")
SERVICE_HZ = 50.0  # wall-clock loop rate: the FDM advances 1/SERVICE_HZ of simulated time per pass


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="daa-sitl", description=__doc__.splitlines()[0])
    p.add_argument("--id", type=int, required=True, help="aircraft id (the MAVLink system id is the same, 1..255)")
    p.add_argument("--mavlink", default="udpout:127.0.0.1:14550", help="MAVLink address (pymavlink URL)")
    p.add_argument("--lat", type=float, required=True, help="initial latitude, deg")
    p.add_argument("--lon", type=float, required=True, help="initial longitude, deg")
    p.add_argument("--alt-ft", type=float, default=8000.0, help="initial altitude, ft above mean sea level")
    p.add_argument("--heading-deg", type=float, default=0.0, help="initial course, deg true")
    p.add_argument("--speed-kt", type=float, default=120.0, help="initial (and held) airspeed, kt")
    p.add_argument("--model", default="DHC6", help="JSBSim aircraft model (bundled with the jsbsim package)")
    p.add_argument("--speed-factor", type=float, default=1.0, help="simulated seconds per wall second")
    p.add_argument("--duration", type=float, default=math.inf, help="simulated seconds to fly")
    p.add_argument("-v", "--verbose", action="store_true")
    return p


def main(argv: list[str] | None = None) -> int:
    a = parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if a.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    if not 1 <= a.id <= 255:
        print("error: --id must be 1..255 (it is the MAVLink system id)", file=sys.stderr)
        return 2
    if not (a.speed_factor > 0 and math.isfinite(a.speed_factor)):
        print("error: --speed-factor must be a positive number", file=sys.stderr)
        return 2
    from world.sitl.mavlink_server import GuidedEndpoint
    from world.sitl.vehicle import FixedWingSim

    try:
        vehicle = FixedWingSim(a.lat, a.lon, a.alt_ft * FT, math.radians(a.heading_deg), a.speed_kt * KT, model=a.model)
    except (ValueError, RuntimeError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    ep = GuidedEndpoint(a.mavlink, vehicle, system_id=a.id)
    dt = 1.0 / SERVICE_HZ
    t_wall0 = time.monotonic()
    try:
        while not stop.is_set() and vehicle.t < a.duration:
            vehicle.step(dt)
            ep.service(vehicle.t)
            lag = t_wall0 + vehicle.t / a.speed_factor - time.monotonic()
            if lag > 0:
                stop.wait(lag)
    except Exception as err:  # the FDM stopped, a socket failed: say so, non-zero
        print(f"error: daa-sitl failed at t={vehicle.t:.1f} s: {type(err).__name__}: {err}", file=sys.stderr)
        return 1
    finally:
        ep.close()
    log.info("daa-sitl %d: stopped at t=%.1f s; %d commands answered", a.id, vehicle.t, len(ep.acks))
    return 0


def cli() -> None:
    sys.exit(main())


if __name__ == "__main__":
    cli()
