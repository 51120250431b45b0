"""Secure runs: mTLS credentials from `daa keys`, Zenoh access control on the world, ids bound to keys."""
from __future__ import annotations

import json
import stat
import subprocess
import time

import pytest
from typer.testing import CliRunner

from bus_schemas import codec, keys
from bus_schemas import messages as msg
from bus_schemas.bus import InMemoryBus
from bus_schemas.security import acl_rules, is_loopback, make_credentials, secure_config
from bus_schemas.zenoh_bus import ZenohBus
from daa.cli import app
from tests.dist_util import PY, Procs, free_port
from world.engine import World
from world.grid import paper_encounter
from world.node import WorldNode

pytestmark = pytest.mark.slow  # the quick tier (-m "not slow") leaves these out: docs/contributing.md

SHORT = ["--track", "90", "--speed", "120", "--t-cpa", "60", "--duration", "90"]


@pytest.fixture(scope="module")
def creds(tmp_path_factory):
    d = tmp_path_factory.mktemp("creds")
    make_credentials(d, [1, 2, 3])
    return d


def test_daa_keys_writes_private_keys_for_their_owner_only(tmp_path):
    r = CliRunner().invoke(app, ["keys", str(tmp_path / "k"), "--aircraft", "1-3"])
    assert r.exit_code == 0, r.output
    names = sorted(p.name for p in (tmp_path / "k").iterdir())
    assert names == sorted(["ca.pem", "ca.key", "world.pem", "world.key"]
                           + [f"aircraft-{i}.{x}" for i in (1, 2, 3) for x in ("pem", "key")]
                           + [f"mavlink-{i}.key" for i in (1, 2, 3)])
    for p in (tmp_path / "k").glob("*.key"):
        assert stat.S_IMODE(p.stat().st_mode) == 0o600
    assert CliRunner().invoke(app, ["keys", str(tmp_path / "k2")]).exit_code == 2  # no aircraft given


def test_acl_gives_each_aircraft_only_its_own_keys():
    acl = acl_rules([2])
    assert acl["default_permission"] == "deny"
    sends = next(r for r in acl["rules"] if r["id"] == "aircraft-2 sends")
    assert sends["key_exprs"] == ["daa/*/ac/2/intent", "daa/*/ac/2/cmd", "daa/*/ac/2/events"]  # not the world's events
    assert not any("config" in k or "tick" in k or "control" in k
                   for r in acl["rules"] if r["flows"] == ["ingress"] and "put" in r["messages"]
                   for k in r["key_exprs"])
    assert is_loopback("tcp/127.0.0.1:7447") and is_loopback("tls/localhost:1") and not is_loopback("tcp/0.0.0.0:1")


def _secure_router(creds, port):
    return ZenohBus(mode="router", listen=[f"tls/127.0.0.1:{port}"],
                    extra_config=secure_config(creds, "world", [1, 2, 3]))


def test_aircraft_3_cannot_publish_or_read_on_aircraft_2_keys(creds):
    port = free_port()
    world = _secure_router(creds, port)
    ep = [f"tls/127.0.0.1:{port}"]
    a2 = ZenohBus(connect=ep, extra_config=secure_config(creds, "aircraft-2"), open_timeout_s=10)
    a3 = ZenohBus(connect=ep, extra_config=secure_config(creds, "aircraft-3"), open_timeout_s=10)
    try:
        got, seen = [], []
        world.subscribe("daa/r/ac/*/cmd", lambda k, p: got.append((k, p)))
        a2.subscribe("daa/r/ac/2/percept", lambda k, p: seen.append(("a2", k)))
        a3.subscribe("daa/r/ac/2/percept", lambda k, p: seen.append(("a3", k)))
        time.sleep(1.0)
        a2.publish("daa/r/ac/2/cmd", b"from 2")
        a3.publish("daa/r/ac/2/cmd", b"forged by 3")
        a3.publish("daa/r/ac/3/cmd", b"from 3")
        a3.publish("daa/r/ac/3/config", b"forged config")
        world.publish("daa/r/ac/2/percept", b"percept of 2")
        t_end = time.monotonic() + 5
        while len(got) < 2 and time.monotonic() < t_end:
            time.sleep(0.1)
        time.sleep(0.5)
        assert sorted(got) == [("daa/r/ac/2/cmd", b"from 2"), ("daa/r/ac/3/cmd", b"from 3")]
        assert seen == [("a2", "daa/r/ac/2/percept")]
    finally:
        for b in (a2, a3, world):
            b.close()


def test_unauthenticated_clients_cannot_connect_to_a_secure_world(creds):
    port = free_port()
    world = _secure_router(creds, port)
    try:
        no_cert = {"transport": {"link": {"tls": {"root_ca_certificate": str(creds / "ca.pem")}}}}
        with pytest.raises(ConnectionError):
            ZenohBus(connect=[f"tls/127.0.0.1:{port}"], extra_config=no_cert, open_timeout_s=2)
        with pytest.raises(ConnectionError):
            ZenohBus(connect=[f"tcp/127.0.0.1:{port}"], open_timeout_s=2)
    finally:
        world.close()


def test_world_refuses_a_command_whose_id_is_not_its_key():
    bus = InMemoryBus()
    w = World(paper_encounter(90, 120, "partial", duration=5, t_cpa=3))
    node = WorldNode(bus, w)
    forged = msg.Command(w.run_id, 2, 0.0, 0.01, 0.0, "")
    bus.publish(keys.cmd(w.run_id, 1), codec.encode(forged))  # aircraft 2's command on aircraft 1's key
    assert node.commands == {}
    assert node.stats.rejected and "not the aircraft of its key" in " ".join(node.stats.rejected)
    bus.publish(keys.cmd(w.run_id, 2), codec.encode(forged))
    assert set(node.commands) == {2}


def test_the_real_time_clock_binds_commands_to_their_key_and_their_agent():
    # the real-time world used to take any valid command: for aircraft 2 on aircraft 1's key, and
    # from a second agent's session (the flood test below found it)
    import threading

    from world.session import SessionWorldNode

    bus = InMemoryBus()
    w = World(paper_encounter(90, 120, "all", duration=5, t_cpa=3))
    node = SessionWorldNode(bus, w, threading.Condition(), realtime=True, sims={})
    mine = msg.Command(w.run_id, 2, 0.0, 0.01, 0.0, "ok", "agent2")
    bus.publish(keys.cmd(w.run_id, 2), codec.encode(mine))
    assert node.commands[2] == mine
    bus.publish(keys.cmd(w.run_id, 1), codec.encode(msg.Command(w.run_id, 2, 0.0, 0.5, 0.0, "ok", "agent2")))
    bus.publish(keys.cmd(w.run_id, 2), codec.encode(msg.Command(w.run_id, 2, 0.0, 0.5, 0.0, "ok", "other")))
    assert node.commands[2] == mine  # neither the wrong key nor the other session got through
    reasons = " ".join(node.stats.rejected)
    assert "not the aircraft of its key" in reasons and "a second agent" in reasons


def test_world_warns_when_it_listens_openly_without_credentials(tmp_path):
    port = free_port()
    p = subprocess.run([PY, "-m", "world.main", "--listen", f"tcp/0.0.0.0:{port}", "--join-timeout", "1", *SHORT],
                       capture_output=True, text=True, timeout=120)
    assert "without --secure" in p.stderr
    # on a network the user says only the run reaches (compose's internal one): no warning
    p = subprocess.run([PY, "-m", "world.main", "--listen", f"tcp/0.0.0.0:{free_port()}", "--trusted-network",
                        "--join-timeout", "1", *SHORT], capture_output=True, text=True, timeout=120)
    assert "without --secure" not in p.stderr and "warning: listening" not in p.stderr
    p = subprocess.run([PY, "-m", "world.main", "--secure", str(tmp_path / "none"), "--join-timeout", "1", *SHORT],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "missing credential file" in p.stderr


def _secure_world(procs, creds, port, run, out, scen):
    return procs.start("world", [PY, "-m", "world.main", "--secure", str(creds), "--listen",
                                 f"tls/127.0.0.1:{port}", "--run", run, "--out", str(out), *scen])


def test_secure_distributed_run_equals_the_inprocess_run(creds, tmp_path):
    procs = Procs(tmp_path)
    try:
        port, out, ref = free_port(), tmp_path / "dist.json", tmp_path / "ref.json"
        scen = [*SHORT, "--equipage", "partial"]
        r = procs.reference(ref, scen)
        w = _secure_world(procs, creds, port, "sec", out, scen)
        own = tmp_path / "aircraft-2-only"  # what an agent host is given: ca.pem and its own pair
        own.mkdir()
        for name in ("ca.pem", "aircraft-2.pem", "aircraft-2.key"):
            (own / name).write_bytes((creds / name).read_bytes())
        for i, ident, folder in ((1, "1", creds), (2, "auto", own)):  # auto: the id of its certificate
            procs.start(f"agent{i}", [PY, "-m", "agent.main", "--id", ident, "--secure", str(folder),
                                      "--connect", f"tls/localhost:{port}", "--run", "sec"])
        assert procs.wait(w, 600) == 0, procs.logs()
        assert procs.wait(r, 600) == 0, procs.logs()
        dist, inproc = json.loads(out.read_text()), json.loads(ref.read_text())
        assert dist["distributed"]["status"] == "completed", procs.logs()
        assert dist["distributed"]["trajectory_sha256"] == inproc["trajectory_sha256"]
        assert dist["status"] == "ok"
    finally:
        procs.close()


def test_forged_stop_abort_config_and_ticks_cannot_end_or_change_a_secure_run(creds, tmp_path):
    """A client with aircraft 2's credentials (a stolen key) publishes, from before the agents join
    to the end, an abort, a stop, aircraft 1's config turned into an unequipped route elsewhere and
    ticks, 100 times a second: the access control drops them all, the run completes and is the
    in-process run bit for bit."""
    import threading

    procs = Procs(tmp_path)
    forger, stop = None, threading.Event()
    try:
        port, out, ref = free_port(), tmp_path / "dist.json", tmp_path / "ref.json"
        scen = [*SHORT, "--equipage", "all"]
        r = procs.reference(ref, scen)
        w = _secure_world(procs, creds, port, "forge", out, scen)
        forger = ZenohBus(connect=[f"tls/127.0.0.1:{port}"], extra_config=secure_config(creds, "aircraft-2"),
                          open_timeout_s=30)
        wp = msg.Waypoint(0.0, 0.0, 0.0)
        forged = [(keys.control("forge"), codec.encode(msg.RunControl("forge", kind, 90.0, 1.0, 0)))
                  for kind in ("abort", "stop")]
        forged.append((keys.config("forge", 1), codec.encode(msg.AgentConfig(
            "forge", 1, 60.0, 2438.4, wp, [msg.Waypoint(9e4, 9e4, 0.0)], False, "none", "common", 1.0, 0.03, {}))))
        sent = [0]

        def forge():
            t = 0
            while not stop.is_set():
                for key, payload in forged:
                    forger.publish(key, payload)
                forger.publish(keys.tick("forge"), codec.encode(msg.Tick("forge", float(t), t)))
                sent[0] += 4
                t += 1
                stop.wait(0.01)

        th = threading.Thread(target=forge, daemon=True)
        th.start()
        time.sleep(0.5)
        for i in (1, 2):
            procs.start(f"agent{i}", [PY, "-m", "agent.main", "--id", str(i), "--secure", str(creds),
                                      "--connect", f"tls/localhost:{port}", "--run", "forge"])
        assert procs.wait(w, 600) == 0, procs.logs()
        stop.set()
        th.join(5)
        assert procs.wait(r, 600) == 0, procs.logs()
        dist, inproc = json.loads(out.read_text()), json.loads(ref.read_text())
        d = dist["distributed"]
        assert d["status"] == "completed" and d["steps"] == 90 and d["commands_missed_live"] == 0, d
        assert d["joins"] == {"1": 1, "2": 1}
        assert d["trajectory_sha256"] == inproc["trajectory_sha256"]
        assert sent[0] > 40, sent
        for p in procs.procs:
            if p.name.startswith("agent"):
                assert procs.wait(p, 30) == 0, procs.logs()  # they stopped on the world's stop, at the end
    finally:
        stop.set()
        if forger is not None:
            forger.close()
        procs.close()


def test_id_auto_with_credentials_of_several_aircraft_is_refused_by_name(creds):
    r = subprocess.run([PY, "-m", "agent.main", "--id", "auto", "--secure", str(creds), "--connect",
                        f"tls/localhost:{free_port()}"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert "aircraft-1.pem, aircraft-2.pem, aircraft-3.pem" in r.stderr and "--id N" in r.stderr, r.stderr


def test_a_users_zenoh_config_is_the_base_and_our_settings_are_written_over_it(tmp_path):
    from bus_schemas.zenoh_bus import zenoh_config

    f = tmp_path / "mine.json5"
    f.write_text('{\n  // mine\n  "mode": "peer",\n  "queries_default_timeout": 4321,\n'
                 '  "transport": { "link": { "tx": { "batch_size": 8192 } } },\n}\n')
    cfg = zenoh_config("client", connect=["tcp/127.0.0.1:7447"], lease_ms=2500, base_file=str(f))
    assert json.loads(cfg.get_json("mode")) == "client"  # ours
    assert json.loads(cfg.get_json("queries_default_timeout")) == 4321  # theirs, kept
    tx = json.loads(cfg.get_json("transport/link/tx"))
    assert tx["batch_size"] == 8192 and tx["lease"] == 2500  # both, in one section
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
    bad = tmp_path / "bad.json5"
    bad.write_text("{ not json")
    with pytest.raises(ValueError, match="bad.json5"):
        zenoh_config("client", base_file=str(bad))
    p = subprocess.run([PY, "-m", "world.main", "--zenoh-config", str(bad), "--join-timeout", "1", *SHORT],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "bad.json5" in p.stderr


def _rss_mb(pid: int) -> float:
    for line in open(f"/proc/{pid}/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise AssertionError("no VmRSS")


FLOOD_S = 30.0  # the probe's flood (issue 27)


def test_a_flood_from_a_credentialed_client_is_bounded_and_counted(creds, tmp_path):
    """30 s of what aircraft 2's credentials may publish (a stolen key, or a second agent): garbage on
    its command, intent and event keys and well-formed 0.5 rad/s commands of another session, as fast
    as one process can, into a secure real-time run of aircraft 1 and 2. The world completes, its
    memory grows by less than 64 MB and the garbage is counted as rejected. Credentials are the
    identity: if the real agent lapses under the flood, the first session to command aircraft 2
    keeps it, so a forged command may be flown, but never beyond 2 deg/s and never unnoticed (it is
    clipped, counted, and the run is degraded). Aircraft 3's credentials, outside the run, get
    nothing in."""
    procs = Procs(tmp_path)
    flood = None
    try:
        port, out = free_port(), tmp_path / "dist.json"
        scen = ["--track", "90", "--speed", "120", "--t-cpa", "150", "--duration", "250", "--equipage", "partial"]
        w = procs.start("world", [PY, "-m", "world.main", "--secure", str(creds), "--listen", f"tls/127.0.0.1:{port}",
                                  "--run", "flood", "--out", str(out), "--clock", "realtime", "--speed-factor", "5",
                                  *scen])
        for i in (1, 2):
            procs.start(f"agent{i}", [PY, "-m", "agent.main", "--id", str(i), "--secure", str(creds),
                                      "--connect", f"tls/localhost:{port}", "--run", "flood"])
        from tests.dist_util import wait_for_line

        wait_for_line(w.logfile, "agents ready; running", 120, w)
        rss0 = _rss_mb(w.pid)
        flood = ZenohBus(connect=[f"tls/127.0.0.1:{port}"], extra_config=secure_config(creds, "aircraft-2"),
                         open_timeout_s=10)
        outsider = ZenohBus(connect=[f"tls/127.0.0.1:{port}"], extra_config=secure_config(creds, "aircraft-3"),
                            open_timeout_s=10)
        junk, n, t_end = b"\xc1" * 1024, 0, time.monotonic() + FLOOD_S
        while time.monotonic() < t_end:
            for key in (keys.cmd("flood", 2), keys.intent("flood", 2), keys.agent_events("flood", 2),
                        keys.events("flood")):
                flood.publish(key, junk)
            t = float(int(time.monotonic()) % 100)
            flood.publish(keys.cmd("flood", 2), codec.encode(msg.Command("flood", 2, t, 0.5, 0.0, "ok", "attacker")))
            outsider.publish(keys.cmd("flood", 3), junk)  # not a run's aircraft: denied by the access control
            n += 6
        outsider.close()
        rss1 = _rss_mb(w.pid)
        flood.close()
        flood = None
        assert procs.wait(w, 300) in (0, 3), procs.logs()
        res = json.loads(out.read_text())
        assert res["distributed"]["status"] == "completed"
        assert rss1 - rss0 < 64.0, (rss0, rss1)
        rejected = res["distributed"]["decode_rejected"]
        assert sum(rejected.values()) > 1000, rejected  # the garbage, counted by reason
        clipped = res["commands_clipped"]["2"]  # a forged 0.5 rad/s command, if flown, is clipped
        assert clipped == 0 or ("commands_clipped" in res["degraded"] and res["status"] == "degraded")
        if not res["absent"]:  # the real agent held aircraft 2 throughout: no forged command got in
            assert clipped == 0, res["absent"]
        assert res["commands_clipped"]["1"] == 0
        # aircraft 1, whose link is not flooded, missed no command: the router's per-link rate limit
        # (security.rate_limits) keeps aircraft 2's flood from costing it anything
        missed1 = [e for e in res["events"] if e["kind"] == "command_missed" and e["ac_id"] == 1]
        assert missed1 == [], missed1[:5]
        print(f"flood: {n} messages in {FLOOD_S:g} s; world RSS {rss0:.0f} -> {rss1:.0f} MB; rejected {rejected}; "
              f"forged commands flown (clipped) {clipped}; absent {res['absent']}")
    finally:
        if flood is not None:
            flood.close()
        procs.close()
