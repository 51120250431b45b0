"""`daa-sitl`: one simulated fixed-wing aircraft (JSBSim) behind ArduPlane's GUIDED MAVLink subset.

    daa-sitl --id 2 --mavlink udpout:127.0.0.1:14550 --lat 47.0 --lon 8.0 --alt-ft 8000 \\
             --heading-deg 90 --speed-kt 120 [--model DHC6] [--speed-factor 1] [--duration 600]

    daa-sitl --id 2 --on-ground --lat 47.0 --lon 8.0 --alt-ft 1500 --speed-kt 48.6 --model J3Cub \\
             --mavlink udpout:127.0.0.1:14550 [--gps-fix-s 20] [--arm-refusals 1]

With ``--on-ground`` it starts disarmed on the field (``--alt-ft`` its elevation): no GPS fix for
``--gps-fix-s``, arming refused ``--arm-refusals`` times after it, launched by TAKEOFF mode and
climbing to TKOFF_ALT (world/sitl/launch.py), as a real ArduPlane is got airborne.

It flies in real time (times ``--speed-factor``), starts in AUTO holding its initial course, sends
heartbeats and telemetry to the MAVLink address, and obeys the GUIDED commands of
``world.sitl.mavlink_server``. The agent's side is ``daa-agent --autopilot URL`` (``agent.autopilot``).

    daa-sitl --id 2 --world tcp/HOST:7447 --run RUN --mavlink udpin:0.0.0.0:14552

With ``--world`` it is instead the truth of aircraft N in a ``daa-world --sitl process`` run: the
world tells it where the aircraft starts, steps it in lock-step and takes its state as the
aircraft's (world/sitl/remote.py); ``--lat``/``--lon``/``--heading-deg``/``--speed-kt`` are the
world's then.

Exit codes: 0 done (duration reached, the world's stop, or SIGINT/SIGTERM), 2 bad arguments, 1 a
failure (also: the world went away).
"""
from __future__ import annotations

import argparse
import logging
import math
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Optional

import typer

from bus_schemas import exit_codes
from bus_schemas.cli_app import App

from bus_schemas.units import FT, KT

log = logging.getLogger("daa.sitl")
SERVICE_HZ = 50.0  # wall-clock loop rate: the FDM advances 1/SERVICE_HZ of simulated time per pass


app = App()


def _print_version(value: bool) -> None:
    if value:
        from world.provenance import package_version

        typer.echo(f"daa-sitl {package_version()}")
        raise typer.Exit()


@app.command(help=__doc__.splitlines()[0])
def _command(
    ctx: typer.Context,
    id: int = typer.Option(..., "--id", help="aircraft id (the MAVLink system id is the same, 1..255)"),
    mavlink: str = typer.Option("udpout:127.0.0.1:14550", help="MAVLink address (pymavlink URL)"),
    world: Optional[str] = typer.Option(None, metavar="ENDPOINT",
                                        help="fly in a daa-world --sitl process run, stepped by the world at this "
                                             "zenoh endpoint (tcp/HOST:7447); the start is the world's"),
    run: str = typer.Option("dist", help="with --world: the run id, as given to daa-world"),
    secure: Optional[Path] = typer.Option(None, metavar="DIR",
                                          help="with --world: credentials folder made by `daa keys --sitl N` (ca.pem, "
                                               "sitl-N.pem/.key; mavlink-N.key signs the MAVLink link unless "
                                               "--mavlink-key names another): mTLS to the world, which admits it "
                                               "only on aircraft N's SITL keys"),
    lat: Optional[float] = typer.Option(None, help="initial latitude, deg (required without --world)"),
    lon: Optional[float] = typer.Option(None, help="initial longitude, deg (required without --world)"),
    alt_ft: float = typer.Option(8000.0, "--alt-ft", help="initial altitude, ft above mean sea level"),
    heading_deg: float = typer.Option(0.0, "--heading-deg", help="initial course, deg true"),
    speed_kt: float = typer.Option(120.0, "--speed-kt", help="initial (and held) airspeed, kt"),
    model: str = typer.Option("DHC6", help="JSBSim aircraft model (bundled with the jsbsim package)"),
    speed_factor: float = typer.Option(1.0, "--speed-factor", help="simulated seconds per wall second"),
    duration: float = typer.Option(math.inf, help="simulated seconds to fly"),
    on_ground: bool = typer.Option(False, "--on-ground", metavar="",
                                   help="start disarmed on the field (--alt-ft: its elevation), to be armed and "
                                        "launched in TAKEOFF mode, as a real autopilot"),
    gps_fix_s: float = typer.Option(20.0, "--gps-fix-s", help="with --on-ground: simulated seconds to a GPS fix "
                                                                "(inf: never; a real ArduPlane SITL took about 20)"),
    arm_refusals: int = typer.Option(0, "--arm-refusals", min=0,
                                     help="with --on-ground: arm requests refused after the fix (the real one "
                                          "refused the first, 'Gyros inconsistent')"),
    mavlink_key: Optional[Path] = typer.Option(None, "--mavlink-key", metavar="FILE",
                                               help="MAVLink 2 signing: the aircraft's mavlink-N.key from `daa keys` "
                                                    "(its agent uses the same); unsigned commands are dropped"),
    verbose: bool = typer.Option(False, "--verbose", "-v", metavar=""),
    version: bool = typer.Option(False, "--version", metavar="", callback=_print_version, is_eager=True,
                                 help="print the version and exit"),
) -> None:
    options = dict(locals())
    del options["version"], options["ctx"]
    # given beside --world, these would be ignored: the world says where and how the aircraft flies
    options["standalone_given"] = [n for n in STANDALONE_OPTIONS
                                   if getattr(ctx.get_parameter_source(n), "name", "DEFAULT") != "DEFAULT"]
    raise typer.Exit(_main(argparse.Namespace(**options)))


STANDALONE_OPTIONS = ("lat", "lon", "alt_ft", "heading_deg", "speed_kt", "model", "speed_factor", "duration",
                      "on_ground", "gps_fix_s", "arm_refusals")


def main(argv: list[str] | None = None) -> int:
    """Run the command line ``argv`` (default: this process's); its exit code."""
    try:
        app(args=argv, prog_name="daa-sitl")
    except SystemExit as e:  # typer always ends by exiting: its code is the command's
        return e.code if isinstance(e.code, int) else (0 if e.code is None else 2)
    return 0


def _main(a: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO if a.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    if not 1 <= a.id <= 255:
        print("error: --id must be 1..255 (it is the MAVLink system id)", file=sys.stderr)
        return exit_codes.BAD_INPUT
    if not (a.speed_factor > 0 and math.isfinite(a.speed_factor)):
        print("error: --speed-factor must be a positive number", file=sys.stderr)
        return exit_codes.BAD_INPUT
    from bus_schemas.security import CredentialsError, read_mavlink_key
    from world.sitl.mavlink_server import GuidedEndpoint

    from bus_schemas.security import mavlink_key_name

    key_file = a.mavlink_key
    if key_file is None and a.secure is not None and (a.secure / mavlink_key_name(a.id)).is_file():
        key_file = a.secure / mavlink_key_name(a.id)
    try:
        key = None if key_file is None else read_mavlink_key(key_file)
    except CredentialsError as err:
        print(f"error: --mavlink-key: {err}", file=sys.stderr)
        return exit_codes.BAD_INPUT
    if a.secure is not None and a.world is None:
        print("error: --secure goes with --world (the credentials are for the world's bus)", file=sys.stderr)
        return exit_codes.BAD_INPUT
    if a.world is not None:
        given = getattr(a, "standalone_given", [])
        if given:
            print(f"error: with --world the world sets the start, the model and the clock; "
                  f"{', '.join('--' + n.replace('_', '-') for n in given)} would be ignored", file=sys.stderr)
            return exit_codes.BAD_INPUT
        return _world_stepped(a, key)
    if a.lat is None or a.lon is None:
        print("error: --lat and --lon are required (or --world: the world says where the aircraft starts)",
              file=sys.stderr)
        return exit_codes.BAD_INPUT
    from world.sitl.launch import GroundStart
    from world.sitl.vehicle import FixedWingSim

    try:
        if a.on_ground:
            vehicle = GroundStart(a.lat, a.lon, a.alt_ft * FT, math.radians(a.heading_deg), a.speed_kt * KT,
                                  gps_fix_s=a.gps_fix_s, arm_refusals=a.arm_refusals, model=a.model)
            # the airframe must trim at that speed and height: say so now, not at the launch
            FixedWingSim(a.lat, a.lon, a.alt_ft * FT + 100.0, 0.0, a.speed_kt * KT, model=a.model)
        else:
            vehicle = FixedWingSim(a.lat, a.lon, a.alt_ft * FT, math.radians(a.heading_deg), a.speed_kt * KT,
                                   model=a.model)
    except (ValueError, RuntimeError) as err:
        print(f"error: {err}", file=sys.stderr)
        return exit_codes.BAD_INPUT
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    ep = GuidedEndpoint(a.mavlink, vehicle, system_id=a.id, signing_key=key,
                        home_alt_m=a.alt_ft * FT if a.on_ground else 0.0)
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
        return exit_codes.FAILED
    finally:
        ep.close()
    log.info("daa-sitl %d: stopped at t=%.1f s; %d commands answered", a.id, vehicle.t, len(ep.acks))
    return 0


def _world_stepped(a: argparse.Namespace, key: bytes | None) -> int:
    """``--world``: the truth of aircraft ``a.id`` on the world's clock (world/sitl/remote.py)."""
    import re

    from bus_schemas import messages as msg
    from bus_schemas.security import CredentialsError, secure_config, sitl_name
    from bus_schemas.zenoh_bus import ZenohBus
    from world.sitl.remote import serve

    if not re.fullmatch(msg.RUN_ID_PATTERN, a.run):
        print(f"error: --run must match {msg.RUN_ID_PATTERN}", file=sys.stderr)
        return exit_codes.BAD_INPUT
    extra = None
    if a.secure is not None:
        if not a.world.startswith("tls/"):
            print(f"error: --secure needs a tls/ --world endpoint, got {a.world}", file=sys.stderr)
            return exit_codes.BAD_INPUT
        try:
            extra = secure_config(a.secure, sitl_name(a.id))
        except CredentialsError as err:
            print(f"error: --secure: {err}", file=sys.stderr)
            return exit_codes.BAD_INPUT
    try:
        bus = ZenohBus(mode="client", connect=[a.world], open_timeout_s=60.0, extra_config=extra)
    except ValueError as err:
        print(f"error: --world: {err}", file=sys.stderr)
        return exit_codes.BAD_INPUT
    except ConnectionError as err:
        print(f"error: {err}", file=sys.stderr)
        return exit_codes.FAILED
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        code = serve(bus, a.run, a.id, a.mavlink, stop, signing_key=key)
    except Exception as err:  # the FDM stopped, a socket failed: say so, non-zero
        print(f"error: daa-sitl {a.id} failed: {type(err).__name__}: {err}", file=sys.stderr)
        return exit_codes.FAILED
    finally:
        bus.close()
    if code:
        print(f"error: daa-sitl {a.id}: the world of run {a.run!r} went away", file=sys.stderr)
    return code


def cli() -> None:
    sys.exit(main())


if __name__ == "__main__":
    cli()
