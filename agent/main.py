"""`daa-agent --id N`: one aircraft's agent in its own process, on Zenoh (see ``world.main``).

Agent side only: this module never imports ``world``. It parses the command line, connects the bus
and runs the session (``agent.session.DistributedAgentNode``: joining, ids handed out at join, the
threads and the lock-step determinism are described there). It exits on ``RunControl`` stop/abort,
on SIGTERM/SIGINT (exit code 0), or when the world's token ``daa/{run}/world/alive`` goes away and
does not come back (exit code 1). Exit codes: the project's table (``bus_schemas.exit_codes``).
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import re
import signal
import sys
import time
from pathlib import Path
from typing import List, Optional

import typer

from agent.session import (CONFIG_RETRY_S, DEFAULT_REJOIN_TIMEOUT_S, DistributedAgentNode,
                           id_from_credentials, ask_for_aircraft, new_session)
from bus_schemas import cli_options as opt
from bus_schemas import codec, exit_codes, keys
from bus_schemas import messages as msg
from bus_schemas.cli_app import App
from bus_schemas.faults import FaultSpec, FaultyBus
from bus_schemas.logics import choose_with
from bus_schemas.security import (CredentialsError, aircraft_name, certificate_problem, mavlink_key_name,
                                  read_mavlink_key, secure_config, tls_refusal)
from bus_schemas.zenoh_bus import DEFAULT_LEASE_MS, DEFAULT_PORT, ZenohBus

log = logging.getLogger("daa.agent")

# An agent with no world to configure it says so after this long, then at doubling intervals up to a
# minute apart (ours: long enough for a world started a moment later not to be reported).
WAITING_NOTICE_S = 5.0
WAITING_NOTICE_MAX_GAP_S = 60.0
EXIT_NO_AIRCRAFT = exit_codes.NO_AGENTS  # --id auto: every aircraft of the run already has an agent
ACK_REPEAT_S = 1.0  # s between acknowledgements of the config until the first percept comes (ours)


# --- command line --------------------------------------------------------------------------------
def _version() -> str:
    from importlib import metadata

    try:
        return metadata.version("daa-mpc")
    except metadata.PackageNotFoundError:
        return "unknown"


NETWORK_PANEL = "Network"
app = App()


def _print_version(value: bool) -> None:
    if value:
        typer.echo(f"daa-agent {_version()}")
        raise typer.Exit()


@app.command(help="One aircraft's DAA agent, connected to daa-world over Zenoh.")
def _command(
    id: str = typer.Option(..., "--id", metavar="N|auto",
                           help="aircraft id (as in the scenario), or auto: the world hands one out at join "
                                "(with --secure: the aircraft of the one certificate in DIR)"),
    connect: Optional[List[str]] = typer.Option(None, metavar="ENDPOINT", rich_help_panel=NETWORK_PANEL,
                                                help=f"world's zenoh endpoint, repeatable (default "
                                                     f"tcp/127.0.0.1:{DEFAULT_PORT}, tls/... with --secure)"),
    zenoh_config: Optional[Path] = typer.Option(None, "--zenoh-config", metavar="FILE", rich_help_panel=NETWORK_PANEL,
                                                help="a Zenoh JSON5 configuration of your own as the base (the "
                                                     "options here are written over it)"),
    secure: Optional[Path] = typer.Option(None, metavar="DIR", rich_help_panel=NETWORK_PANEL,
                                          help="credentials folder made by `daa keys` (this aircraft's "
                                               "aircraft-N.pem/.key and ca.pem): mTLS to the world, which admits it "
                                               "only on its own keys"),
    mode: str = typer.Option("client", rich_help_panel=NETWORK_PANEL, help="client | peer: zenoh mode"),
    run: str = typer.Option("dist", rich_help_panel=NETWORK_PANEL, help="run id, as given to daa-world"),
    connect_timeout: float = typer.Option(60.0, "--connect-timeout", rich_help_panel=NETWORK_PANEL,
                                          help="seconds to keep trying to connect"),
    lease_ms: int = typer.Option(DEFAULT_LEASE_MS, "--lease-ms", rich_help_panel=NETWORK_PANEL,
                                 help="zenoh link lease, ms"),
    rejoin_timeout: float = typer.Option(DEFAULT_REJOIN_TIMEOUT_S, "--rejoin-timeout", rich_help_panel=NETWORK_PANEL,
                                         help="seconds to wait for a lost world (a partition) to come back "
                                              "before exiting with code 1; 0: exit at once"),
    mavlink_key: Optional[Path] = typer.Option(None, "--mavlink-key", metavar="FILE",
                                               help="with --autopilot: MAVLink 2 signing with this key (default "
                                                    "with --secure DIR: DIR/mavlink-N.key); messages from the "
                                                    "autopilot that are not signed with it are dropped"),
    autopilot: Optional[str] = typer.Option(None, metavar="URL",
                                            help="fly a MAVLink autopilot in GUIDED (pymavlink URL: udpout:HOST:PORT "
                                                 "for daa-world's hosted SITL, udpin:0.0.0.0:14550 for ArduPlane "
                                                 "SITL's --out): own state from its telemetry, turn rates as heading "
                                                 "targets (agent/autopilot.py)"),
    record: Optional[Path] = typer.Option(None, metavar="FILE.rrd",
                                          help="record this agent's decisions (commands sent, plans, neighbour "
                                               "predictions) in Rerun; join it with the world's file: daa "
                                               "merge-recordings OUT.rrd WORLD.rrd FILE.rrd ..."),
    faults: Optional[str] = typer.Option(None, metavar="drop=P,delay=S,dup=P,seed=N", rich_help_panel=NETWORK_PANEL,
                                         help="for tests: lose, delay (uniform on [0, 2S] s, so also reorder) and "
                                              "duplicate what this agent publishes (bus_schemas/faults.py)"),
    logic: Optional[str] = typer.Option(None, rich_help_panel=opt.LOGIC_PANEL,
                                        help="fly this preset or installed logic instead of the one the world "
                                             "configures (an equipped aircraft only; the world records it)"),
    logic_config: opt.LogicConfig = None,
    settings: opt.Set = None,
    verbose: bool = typer.Option(False, "--verbose", "-v", metavar=""),
    version: bool = typer.Option(False, "--version", metavar="", callback=_print_version, is_eager=True,
                                 help="print the version and exit"),
) -> None:
    options = dict(locals())
    del options["version"]
    options["connect"] = list(options["connect"] or []) or None
    options["settings"] = list(options["settings"] or [])
    raise typer.Exit(_run_limited(argparse.Namespace(**options)))


# one BLAS thread: the MPC's matrices are small, and every aircraft is a process of its own
BLAS_THREADS = 1


def main(argv: list[str] | None = None) -> int:
    """Run the command line ``argv`` (default: this process's); its exit code."""
    try:
        app(args=argv, prog_name="daa-agent")
    except SystemExit as e:  # typer always ends by exiting: its code is the command's
        return e.code if isinstance(e.code, int) else (0 if e.code is None else 2)
    return 0


def _run_limited(a: argparse.Namespace) -> int:
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=BLAS_THREADS, user_api="blas"):
        return _main(a)


def _main(a: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO if a.verbose else logging.WARNING,
                        format=f"%(asctime)s daa-agent[{a.id}] %(levelname)s %(message)s")
    if a.mode not in ("client", "peer"):
        print(f"error: --mode must be client or peer, got {a.mode!r}", file=sys.stderr)
        return exit_codes.BAD_INPUT
    if not (math.isfinite(a.rejoin_timeout) and a.rejoin_timeout >= 0):
        print(f"error: --rejoin-timeout must be a finite number of seconds >= 0, got {a.rejoin_timeout}", file=sys.stderr)
        return exit_codes.BAD_INPUT
    auto = a.id.strip().lower() == "auto"
    if not auto:
        try:
            a.id = int(a.id)
        except ValueError:
            print(f"error: --id must be an aircraft id or auto, got {a.id!r}", file=sys.stderr)
            return exit_codes.BAD_INPUT
    elif a.autopilot is not None:
        print("error: --autopilot flies one aircraft's autopilot: give that aircraft's --id N", file=sys.stderr)
        return exit_codes.BAD_INPUT
    elif a.secure is not None:
        try:
            a.id = id_from_credentials(a.secure)
        except CredentialsError as err:
            print(f"error: --secure: {err}", file=sys.stderr)
            return exit_codes.BAD_INPUT
        auto = False
    if (not auto and not (0 <= a.id <= msg.AC_ID_MAX)) or not re.fullmatch(msg.RUN_ID_PATTERN, a.run):
        print(f"error: --id must be in 0..{msg.AC_ID_MAX} and --run must match {msg.RUN_ID_PATTERN}", file=sys.stderr)
        return exit_codes.BAD_INPUT
    connect = a.connect or [f"{'tls' if a.secure else 'tcp'}/127.0.0.1:{DEFAULT_PORT}"]
    extra = None
    try:
        if a.secure is not None:
            plain = [ep for ep in connect if not ep.startswith("tls/")]
            if plain:
                print(f"error: --secure needs tls/ endpoints, got {', '.join(plain)}", file=sys.stderr)
                return exit_codes.BAD_INPUT
            extra = secure_config(a.secure, aircraft_name(a.id))
            problem = certificate_problem(a.secure, aircraft_name(a.id))
            if problem:
                print(f"error: --secure: {problem}", file=sys.stderr)
                return exit_codes.BAD_INPUT
    except CredentialsError as err:
        print(f"error: --secure: {err}", file=sys.stderr)
        return exit_codes.BAD_INPUT
    try:
        faults = None if a.faults is None else FaultSpec.parse(a.faults)
        own_logic = None
        if a.logic is not None or a.logic_config is not None or a.settings:
            if a.logic is None and a.logic_config is None:
                raise ValueError("--set goes with the logic it sets: give --logic or --logic-config")
            p, logic_settings = choose_with(a.logic, None if a.logic_config is None else str(a.logic_config),
                                            a.settings)
            own_logic = (p.logic, p.resolved_policy(), logic_settings)
    except ValueError as err:  # LogicError too: it names the logic or the setting
        print(f"error: {err}", file=sys.stderr)
        return exit_codes.BAD_INPUT
    key_file = a.mavlink_key
    if key_file is None and a.secure is not None and a.autopilot is not None \
            and (a.secure / mavlink_key_name(a.id)).is_file():
        key_file = a.secure / mavlink_key_name(a.id)
    try:
        mavlink_key = None if key_file is None else read_mavlink_key(key_file)
    except CredentialsError as err:
        print(f"error: --mavlink-key: {err}", file=sys.stderr)
        return exit_codes.BAD_INPUT
    if connect:
        print(f"daa-agent[{a.id}]: connecting to {', '.join(connect)} for run {a.run!r}, up to "
              f"{a.connect_timeout:g} s (--connect-timeout)", file=sys.stderr, flush=True)
    try:
        bus = ZenohBus(mode=a.mode, connect=connect, lease_ms=a.lease_ms, open_timeout_s=a.connect_timeout,
                       extra_config=extra, config_file=a.zenoh_config)
    except ValueError as err:  # endpoints, --zenoh-config: bad input, named
        print(f"error: {err}", file=sys.stderr)
        return exit_codes.BAD_INPUT
    except ConnectionError as err:
        why = [r for r in (tls_refusal(ep, a.secure, aircraft_name(a.id)) for ep in connect) if r] \
            if a.secure is not None else []
        print(f"error: {'; '.join(why) or err}", file=sys.stderr)
        return exit_codes.FAILED
    session = new_session()
    claim = None
    if auto:  # the world hands out an aircraft that has no agent yet, to a claimant that is there
        claim = bus.declare_token(keys.claimant(a.run, session))
        answer = ask_for_aircraft(bus, a.run, session, a.connect_timeout)
        if answer is None or answer.ac_id is None:
            claim.undeclare()
            print("error: --id auto: " + (f"the world of run {a.run!r} did not answer within {a.connect_timeout:g} s"
                                          if answer is None else f"no aircraft left to fly: {answer.detail}"),
                  file=sys.stderr)
            bus.close()
            return 1 if answer is None else EXIT_NO_AIRCRAFT
        a.id = answer.ac_id
        for h in logging.getLogger().handlers:
            h.setFormatter(logging.Formatter(f"%(asctime)s daa-agent[{a.id}] %(levelname)s %(message)s"))
        print(f"daa-agent: the world handed out aircraft {a.id}", file=sys.stderr, flush=True)
    if faults is not None:
        bus = FaultyBus(bus, faults)
    recorder = None
    if a.record is not None:
        from agent.recording import AgentRecorder

        try:
            recorder = AgentRecorder(a.run, a.id, a.record)
        except Exception as err:  # a folder that cannot be written: named, before joining the run
            print(f"error: --record {a.record}: {err}", file=sys.stderr)
            bus.close()
            return exit_codes.BAD_INPUT
    node = DistributedAgentNode(bus, a.run, a.id, autopilot_url=a.autopilot, rejoin_timeout_s=a.rejoin_timeout,
                                mavlink_key=mavlink_key, session=session, logic=own_logic)
    node.recorder = recorder
    signal.signal(signal.SIGTERM, lambda *_: node._finish("SIGTERM"))
    signal.signal(signal.SIGINT, lambda *_: node._finish("SIGINT"))
    token = bus.declare_token(keys.alive(a.run, a.id))
    t_token = t_ack = t_start = time.monotonic()
    notice_after = WAITING_NOTICE_S
    log.info("aircraft %d: connected to %s, token declared", a.id, ", ".join(connect))
    try:
        while not node.stop.wait(0.5):
            waited = time.monotonic() - t_start
            if not node.configured.is_set() and waited >= notice_after:  # say what it waits for, and how long
                print(f"daa-agent[{a.id}]: waiting for the world of run {a.run!r} at {', '.join(connect)}: no config "
                      f"after {waited:.0f} s; it keeps waiting until the world starts (Ctrl-C stops it)",
                      file=sys.stderr, flush=True)
                notice_after = min(2 * notice_after, notice_after + WAITING_NOTICE_MAX_GAP_S)
            if node.world_lost_for() > a.rejoin_timeout > 0:
                node._finish("world lost")
                break
            if node.duplicate_suspected():
                print(f"error: aircraft {a.id} already has an agent: the run goes on without this one",
                      file=sys.stderr)
                bus.publish(keys.agent_events(a.run, a.id), codec.encode(msg.Event(
                    a.run, 0.0, "agent_gave_up", a.id,
                    f"session={node.session}: percepts for this aircraft but no config")))
                node._finish("refused")
                break
            if time.monotonic() - t_ack >= ACK_REPEAT_S:
                node.building_again()
                node.ack_again()
                t_ack = time.monotonic()
            if claim is not None and node.configured.is_set():  # its own token holds the aircraft now
                claim.undeclare()
                claim = None
            if not node.config_arrived.is_set() and time.monotonic() - t_token > CONFIG_RETRY_S:
                log.info("aircraft %d: no config yet; declaring the token again", a.id)
                token.undeclare()
                token = bus.declare_token(keys.alive(a.run, a.id))
                t_token = time.monotonic()
    finally:
        token.undeclare()
        if claim is not None:
            claim.undeclare()
        node.close()
        if node.recorder is not None:
            node.recorder.close()  # after the decision thread has stopped: the file gets its footer
        if node.autopilot is not None:
            node.autopilot.close()
        bus.close()
    if faults is not None:  # what was lost on the way out, for the test that compares it with the world's counts
        print(f"daa-agent[{a.id}]: faults injected: {json.dumps(bus.counts, sort_keys=True)}", file=sys.stderr, flush=True)
    w = node.intent_waits
    log.info("aircraft %d: exit (%s): %d decisions, intent waits %d (%.2f s, %d timeouts), %d percepts skipped, "
             "%d queued messages dropped, %d ticks answered again, bus drops %s", a.id, node.stop_reason, node.decisions,
             w["n"], w["total_s"], w["timeouts"], node.skipped_states, node.dropped_queued, node.resent,
             bus.dropped or "none")
    if node.stop_reason in ("stop", "SIGTERM", "SIGINT") and not node.configured.is_set():
        # the run ended (or this agent was stopped) before it had its aircraft: it flew nothing
        print(f"error: aircraft {a.id}: the run ended before this agent got its config ({node.stop_reason})",
              file=sys.stderr)
        return exit_codes.FAILED
    if node.stop_reason == "abort":
        print(f"error: aircraft {a.id}: the world aborted the run (it gave up waiting for agents, or was "
              "interrupted)", file=sys.stderr)
        return exit_codes.FAILED
    if node.decisions_failed:
        print(f"warning: aircraft {a.id}: {node.decisions_failed} decisions failed (the world flew its fallback)",
              file=sys.stderr)
    return exit_codes.FAILED if node.stop_reason in ("world lost", "logic failed", "refused") else exit_codes.OK


def cli() -> None:
    sys.exit(main())


if __name__ == "__main__":
    cli()
