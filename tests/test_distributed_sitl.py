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


SHORT_SITL = ["--track", "90", "--speed", "120", "--equipage", "partial", "--dynamics", "sitl", "--t-cpa", "100",
              "--duration", "150"]


def _sitl_process(procs, port, mav_port, run, name="sitl2"):
    import sys

    return procs.start(name, [sys.executable, "-m", "world.sitl.main", "--id", "2", "--world", f"tcp/127.0.0.1:{port}",
                              "--run", run, "--mavlink", f"udpin:127.0.0.1:{mav_port}", "-v"])


def test_a_daa_sitl_process_is_the_truth_of_its_aircraft_and_flies_as_the_hosted_one(procs, tmp_path):
    """`daa-world --sitl process`: AC2's JSBSim vehicle and autopilot run in their own `daa-sitl --world`
    process, stepped by the world; the run is the hosted-SITL run, trajectories bit for bit."""
    runs = {}
    for mode in ("process", "hosted"):
        port, mav_port, out = free_port(), free_port(udp=True), tmp_path / f"{mode}.json"
        extra = ["--sitl", mode, "--progress", "50"] + ([] if mode == "process" else
                                                       ["--sitl-mavlink", f"2=udpin:127.0.0.1:{mav_port}"])
        w = procs.world(port, out, SHORT_SITL, run=f"sitl{mode}", extra=extra, name=f"world-{mode}")
        sim = _sitl_process(procs, port, mav_port, f"sitl{mode}") if mode == "process" else None
        procs.agent(1, port, run=f"sitl{mode}", name=f"agent1-{mode}")
        a2 = procs.agent(2, port, run=f"sitl{mode}", name=f"agent2-{mode}",
                         extra=["--autopilot", f"udpout:127.0.0.1:{mav_port}", "-v"])
        assert procs.wait(w, 900) == 0, procs.logs()
        assert procs.wait(a2, 30) == 0 and "in GUIDED" in a2.logfile.read_text()
        if sim is not None:
            assert procs.wait(sim, 30) == 0, procs.logs()  # it stops on the world's stop
            assert "run stop after 150 steps" in sim.logfile.read_text()
        runs[mode] = json.loads(out.read_text())
    p, h = runs["process"], runs["hosted"]
    assert p["status"] == "ok" and p["distributed"]["status"] == "completed" and p["distributed"]["steps"] == 150
    assert not p["ldwc"] and not p["nmac"]
    assert p["sitl"]["2"]["process"] and p["sitl"]["2"]["guidance_received"] == 150
    assert p["sitl"]["2"]["guidance_missed"] == 0
    assert p["distributed"]["trajectory_sha256"] == h["distributed"]["trajectory_sha256"]
    assert (p["hmd_m"], p["afd_m"]) == (h["hmd_m"], h["afd_m"])


def test_a_daa_sitl_process_that_dies_fails_the_run_and_keeps_the_steps_flown(procs, tmp_path):
    import signal

    from tests.dist_util import wait_for_line

    port, mav_port, out = free_port(), free_port(udp=True), tmp_path / "dist.json"
    w = procs.world(port, out, SHORT_SITL, run="sitldies", extra=["--sitl", "process", "--progress", "10",
                                                                  "--deadline", "30"])
    sim = _sitl_process(procs, port, mav_port, "sitldies")
    procs.agent(1, port, run="sitldies")
    procs.agent(2, port, run="sitldies", extra=["--autopilot", f"udpout:127.0.0.1:{mav_port}"])
    wait_for_line(w.logfile, "t=20 s", 300, w)
    sim.send_signal(signal.SIGKILL)
    assert procs.wait(w, 120) == 1, procs.logs()  # the truth of AC2 is gone: no result may look whole
    res = json.loads(out.read_text())
    assert res["status"] == "failed" and res["distributed"]["status"] == "failed"
    assert "did not answer the step" in res["error"]
    assert 20 <= res["distributed"]["steps"] < 150
    assert "the run failed at t=" in w.logfile.read_text()


def test_sitl_processes_refuse_what_they_cannot_do_yet(tmp_path):
    """No credentials and no real-time clock for daa-sitl --world yet: refused up front, named."""
    import subprocess
    import sys

    from bus_schemas.security import make_credentials

    make_credentials(tmp_path / "creds", [1, 2])
    base = [sys.executable, "-m", "world.main", "--track", "90", "--equipage", "partial", "--dynamics", "sitl",
            "--sitl", "process", "--join-timeout", "5"]
    for extra, says in ((["--secure", str(tmp_path / "creds"), "--listen", f"tls/127.0.0.1:{free_port()}"], "--secure"),
                        (["--clock", "realtime", "--listen", f"tcp/127.0.0.1:{free_port()}"], "lock-step")):
        r = subprocess.run(base + extra, capture_output=True, text=True, timeout=120)
        assert r.returncode == 2 and says in r.stderr, r.stderr
