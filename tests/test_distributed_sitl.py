"""End to end over Zenoh: the 90 deg / 120 kt partial encounter with AC2 on a JSBSim autopilot hosted
by daa-world, flown by `daa-agent --autopilot` through MAVLink (GUIDED), in lock-step."""
from __future__ import annotations

import json

import pytest

from tests.dist_util import Procs, free_port

RHO_M = 3334.0  # the MPC's separation, m (domain-notes)


@pytest.fixture
def procs(tmp_path):
    p = Procs(tmp_path)
    yield p
    p.close()


def test_agent_flies_a_hosted_sitl_autopilot_over_mavlink_and_keeps_well_clear(procs, tmp_path):
    port, mav_port, out = free_port(), free_port(udp=True), tmp_path / "dist.json"
    w = procs.world(port, out, ["--track", "90", "--speed", "120", "--equipage", "partial", "--dynamics", "sitl"],
                    run="sitl", extra=["--sitl-mavlink", f"2=udpin:127.0.0.1:{mav_port}", "--progress", "100"])
    procs.agent(1, port, run="sitl")
    a2 = procs.agent(2, port, run="sitl", extra=["--autopilot", f"udpout:127.0.0.1:{mav_port}", "-v"])
    assert procs.wait(w, 900) == 0, procs.logs()
    res = json.loads(out.read_text())
    assert res["status"] == "ok" and res["distributed"]["steps"] == 600
    assert not res["ldwc"] and not res["nmac"] and res["hmd_m"] > 0.9 * RHO_M  # measured 3341 m
    s = res["sitl"]["2"]
    assert s["guidance_received"] == 600 and s["guidance_missed"] == 0  # every tick's guidance, in time
    assert res["turn_rate_tracking"]["2"]["rms_deg_s"] < 1.0
    assert procs.wait(a2, 30) == 0
    assert "in GUIDED" in a2.logfile.read_text()


def test_autopilot_without_a_sitl_aircraft_fails_the_agent(procs, tmp_path):
    port, out = free_port(), tmp_path / "dist.json"
    w = procs.world(port, out, ["--track", "90", "--equipage", "partial", "--duration", "20", "--t-cpa", "10"],
                    run="nositl", extra=["--join-timeout", "20"])
    a2 = procs.agent(2, port, run="nositl", extra=["--autopilot", f"udpout:127.0.0.1:{free_port(udp=True)}"])
    assert procs.wait(a2, 60) == 1
    assert "no frame origin" in a2.logfile.read_text()
    w.kill()


def test_secure_run_signs_the_mavlink_link_with_the_aircrafts_key(procs, tmp_path):
    """--secure on both sides: Zenoh over mTLS, and the hosted autopilot and its agent sign MAVLink
    with the folder's mavlink-2.key (found by the agent without an option)."""
    import sys

    from bus_schemas.security import make_credentials

    creds = tmp_path / "creds"
    make_credentials(creds, [1, 2])
    port, mav_port, out = free_port(), free_port(udp=True), tmp_path / "dist.json"
    w = procs.start("world", [sys.executable, "-m", "world.main", "--secure", str(creds), "--listen",
                              f"tls/127.0.0.1:{port}", "--run", "sitlsec", "--out", str(out), "--track", "90",
                              "--speed", "120", "--equipage", "partial", "--dynamics", "sitl", "--t-cpa", "100",
                              "--duration", "150", "--sitl-mavlink", f"2=udpin:127.0.0.1:{mav_port}"])
    agents = [procs.start(f"agent{i}", [sys.executable, "-m", "agent.main", "--id", str(i), "--secure", str(creds),
                                        "--connect", f"tls/localhost:{port}", "--run", "sitlsec", "-v",
                                        *(["--autopilot", f"udpout:127.0.0.1:{mav_port}"] if i == 2 else [])])
              for i in (1, 2)]
    assert procs.wait(w, 900) == 0, procs.logs()
    res = json.loads(out.read_text())
    assert res["status"] == "ok" and res["sitl"]["2"]["guidance_missed"] == 0
    assert res["sitl"]["2"]["guidance_received"] == 150
    log2 = agents[1].logfile.read_text()
    assert procs.wait(agents[1], 30) == 0 and "in GUIDED" in log2 and "MAVLink 2 signing" in log2
    # an agent with another aircraft's key takes none of the autopilot's messages: it fails, named
    w = procs.start("world2", [sys.executable, "-m", "world.main", "--secure", str(creds), "--listen",
                               f"tls/127.0.0.1:{port}", "--run", "sitlsec2", "--join-timeout", "60", "--track", "90",
                               "--equipage", "partial", "--dynamics", "sitl", "--t-cpa", "100", "--duration", "150",
                               "--sitl-mavlink", f"2=udpin:127.0.0.1:{mav_port}"])
    bad = procs.start("agent2-badkey", [sys.executable, "-m", "agent.main", "--id", "2", "--secure", str(creds),
                                        "--connect", f"tls/localhost:{port}", "--run", "sitlsec2", "--autopilot",
                                        f"udpout:127.0.0.1:{mav_port}", "--mavlink-key", str(creds / "mavlink-1.key")])
    assert procs.wait(bad, 120) == 1, procs.logs()
    assert "no heartbeat from the autopilot" in bad.logfile.read_text()
    w.kill()
