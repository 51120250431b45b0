"""`daa-world`: host one run for agents in other processes (or on other hosts), over Zenoh.

World side only: this module never imports ``agent``. It parses the command line, builds the
scenario (``world.encounter``, the options `daa run` shares) and the bus, and runs the session
(``world.session.DistributedWorld``: topology, liveliness, start, clocks and the result file are
described there).

Exit codes: the project's table (``bus_schemas.exit_codes``): 0 the run completed, 1 a failure (the
steps flown are written, ``status: failed``), 2 bad input, 3 completed but degraded (commands
clipped, refused or missed, solver fallbacks, SITL guidance missed; results written), 4 the agents
did not join in time, 130 interrupted (partial results written).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import re
import signal
import sys
import threading
import time
from pathlib import Path
from typing import List, Optional

import typer

from bus_schemas import cli_options as opt
from bus_schemas import exit_codes
from bus_schemas import messages as msg
from bus_schemas.cli_app import App
from bus_schemas.faults import FaultSpec, FaultyBus
from bus_schemas.security import WORLD as WORLD_ROLE
from bus_schemas.security import CredentialsError, certificate_problem, is_loopback, rate_limits, secure_config
from bus_schemas.vocabulary import CLOCKS, SITL_HOSTINGS, ZENOH_MODES, one_of
from bus_schemas.zenoh_bus import DEFAULT_LEASE_MS, DEFAULT_PORT, ZenohBus
from world.encounter import EncounterOptions
from world.encounter import build_scenario as encounter_scenario
from world.provenance import package_version
from world.scenario import Scenario, ScenarioError, to_toml_dict
from world.session import BUILD_TIMEOUT_S, DEFAULT_REJOIN_WAIT_S, SITL_BASE_PORT, DistributedWorld, Interrupted

log = logging.getLogger("daa.world")

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = exit_codes.OK, exit_codes.FAILED, exit_codes.BAD_INPUT
EXIT_DEGRADED, EXIT_NO_AGENTS, EXIT_INTERRUPTED = exit_codes.DEGRADED, exit_codes.NO_AGENTS, exit_codes.INTERRUPTED


# --- command line --------------------------------------------------------------------------------
def build_scenario(a: argparse.Namespace) -> Scenario:
    """The scenario of the command line: a file, or one encounter of the paper grid (world.encounter)."""
    return encounter_scenario(EncounterOptions.of(vars(a)))


NETWORK_PANEL, CLOCK_PANEL, OUTPUT_PANEL = "Network", "Clock", "Output"
app = App()


def _version(value: bool) -> None:
    if value:
        typer.echo(f"daa-world {package_version()}")
        raise typer.Exit()


CHOICES = {"mode": ZENOH_MODES, "clock": CLOCKS, "sitl": SITL_HOSTINGS}


@app.command(help="Host one DAA run for daa-agent processes over Zenoh.")
@opt.with_encounter_options
def _command(
    encounter: dict,
    sitl_mavlink: Optional[List[str]] = typer.Option(None, "--sitl-mavlink", metavar="ID=URL",
                                                     rich_help_panel=opt.PANEL,
                                                     help="where aircraft ID's hosted autopilot listens, repeatable "
                                                          f"(default udpin:127.0.0.1:{SITL_BASE_PORT}+ID)"),
    sitl: str = typer.Option("hosted", rich_help_panel=opt.PANEL,
                             help="hosted | process: SITL aircraft flown here, or each by its own `daa-sitl --id N "
                                  "--world ENDPOINT` process, which joins like an agent (lock-step; with --secure, "
                                  "as sitl-N of `daa keys --sitl`)"),
    run: str = typer.Option("dist", rich_help_panel=NETWORK_PANEL, help="run id: the agents must use the same"),
    listen: Optional[List[str]] = typer.Option(None, metavar="ENDPOINT", rich_help_panel=NETWORK_PANEL,
                                               help=f"zenoh endpoint to listen on, repeatable (default "
                                                    f"tcp/127.0.0.1:{DEFAULT_PORT}, or tls/0.0.0.0:{DEFAULT_PORT} "
                                                    "with --secure)"),
    trusted_network: bool = typer.Option(False, "--trusted-network", metavar="", rich_help_panel=NETWORK_PANEL,
                                         help="the --listen endpoints are on a network only this run's processes "
                                              "reach (compose's internal network): no warning about listening "
                                              "beyond loopback without --secure"),
    zenoh_config: Optional[Path] = typer.Option(None, "--zenoh-config", metavar="FILE", rich_help_panel=NETWORK_PANEL,
                                                help="a Zenoh JSON5 configuration of your own as the base: the options "
                                                     "here (mode, endpoints, lease, no scouting, no shared memory, "
                                                     "--secure) are written over it, the rest of the file is kept"),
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
                                       help="seconds to wait for all agents (and, beyond it, up to "
                                            f"{BUILD_TIMEOUT_S:g} s for one that reports it is building its logic)"),
    rejoin_wait: float = typer.Option(DEFAULT_REJOIN_WAIT_S, "--rejoin-wait", rich_help_panel=CLOCK_PANEL,
                                      help="lockstep: seconds the clock waits for an agent of the run that is "
                                           "gone (a partition) before flying on without it; 0: never waits"),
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
    del options["version"]
    options.update(options.pop("encounter"))
    raise typer.Exit(_main(_namespace(options)))


def _namespace(options: dict) -> argparse.Namespace:
    for name in ("sitl_mavlink", "connect", "settings"):  # repeatable, none given: an empty list
        options[name] = list(options.get(name) or [])
    if options["listen"] is not None:
        options["listen"] = list(options["listen"]) or None
    return argparse.Namespace(**options)


def parse_args(argv: list[str]) -> argparse.Namespace:
    """The options of a daa-world command line, parsed as the command does (for tools and tests)."""
    ctx = typer.main.get_command(app).make_context("daa-world", list(argv))
    return _namespace(dict(ctx.params))


def _network(a: argparse.Namespace, sc: Scenario) -> tuple[list[str], dict | None]:
    """Listen endpoints and the Zenoh settings of --secure; warns about an open, insecure world."""
    if a.secure is None:
        listen = a.listen if a.listen is not None else [f"tcp/127.0.0.1:{DEFAULT_PORT}"]
        exposed = [ep for ep in listen if not is_loopback(ep)]
        if exposed and not getattr(a, "trusted_network", False):
            print(f"warning: listening on {', '.join(exposed)} without --secure: any process that reaches it "
                  "can read the run and steer any aircraft (see `daa keys`)", file=sys.stderr, flush=True)
        return listen, None
    listen = a.listen if a.listen is not None else [f"tls/0.0.0.0:{DEFAULT_PORT}"]
    plain = [ep for ep in listen + list(a.connect) if not ep.startswith("tls/")]
    if plain:
        raise ValueError(f"--secure needs tls/ endpoints, got {', '.join(plain)}")
    sitl = [ac.id for ac in sc.aircraft if ac.dynamics == "sitl"] if a.sitl == "process" else []
    cfg = secure_config(a.secure, WORLD_ROLE, [ac.id for ac in sc.aircraft], sitl)  # names a missing file
    problem = certificate_problem(a.secure, WORLD_ROLE)  # an expired or another's certificate, before listening
    if problem:
        raise CredentialsError(problem)
    return listen, cfg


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
            one_of(f"--{name}", getattr(a, name), allowed)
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
        extra = {**(extra or {}), "downsampling": rate_limits()}  # a flood from one link costs the others nothing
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
                              sitl_processes=(a.sitl == "process"), authenticated=a.secure is not None,
                              rejoin_wait_s=a.rejoin_wait)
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
