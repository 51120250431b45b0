"""End to end over Zenoh: the 90 deg / 120 kt partial encounter with AC2 on a JSBSim autopilot hosted
by daa-world, flown by `daa-agent --autopilot` through MAVLink (GUIDED), in lock-step."""
from __future__ import annotations

import json

import pytest

from tests.dist_util import Procs, free_port

pytestmark = pytest.mark.slow  # the quick tier (-m "not slow") leaves these out: docs/contributing.md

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
    assert not res["ldwc"] and not res["nmac"] and res["hmd_m"] > 0.9 * RHO_M  # measured 3364 m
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
    """No real-time clock for daa-sitl --world yet, and its MAVLink address is its own: refused up
    front, named."""
    import subprocess
    import sys

    base = [sys.executable, "-m", "world.main", "--track", "90", "--equipage", "partial", "--dynamics", "sitl",
            "--sitl", "process", "--join-timeout", "5", "--listen", f"tcp/127.0.0.1:{free_port()}"]
    for extra, says in ((["--clock", "realtime"], "lock-step"), (["--sitl-mavlink", "2=udpin:127.0.0.1:1"], "--sitl-mavlink")):
        r = subprocess.run(base + extra, capture_output=True, text=True, timeout=120)
        assert r.returncode == 2 and says in r.stderr, r.stderr
    # the world sets a stepped vehicle's start, model and clock: standalone options beside --world are refused
    r = subprocess.run([sys.executable, "-m", "world.sitl.main", "--id", "2", "--world", "tcp/127.0.0.1:1",
                        "--model", "c172x", "--lat", "3"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "--lat, --model would be ignored" in r.stderr, r.stderr


def test_a_secure_daa_sitl_process_flies_and_no_agent_can_forge_its_truth(procs, tmp_path):
    """--secure everywhere: the daa-sitl process joins as sitl-2 (`daa keys --sitl 2`), signs its
    MAVLink link with mavlink-2.key, and the world admits it on aircraft 2's SITL keys only. A client
    with aircraft 2's credentials publishes forged SITL states (its aircraft elsewhere) 100 times a
    second: the access control drops them, and the run is the insecure one bit for bit."""
    import sys
    import threading
    import time

    from bus_schemas import codec, keys
    from bus_schemas import messages as msg
    from bus_schemas.security import make_credentials, secure_config
    from bus_schemas.zenoh_bus import ZenohBus

    creds = tmp_path / "creds"
    make_credentials(creds, [1, 2], sitl_ids=[2])
    sitl_dir = tmp_path / "sitl-2-only"  # what the SITL host is given
    sitl_dir.mkdir()
    for name in ("ca.pem", "sitl-2.pem", "sitl-2.key", "mavlink-2.key"):
        (sitl_dir / name).write_bytes((creds / name).read_bytes())
    runs, forged = {}, [0]
    for mode in ("insecure", "secure"):
        port, mav_port, out = free_port(), free_port(udp=True), tmp_path / f"{mode}.json"
        sec = mode == "secure"
        proto = "tls" if sec else "tcp"
        run = f"sitl{mode}"
        w = procs.start(f"world-{mode}", [sys.executable, "-m", "world.main", "--listen", f"{proto}/127.0.0.1:{port}",
                                          "--run", run, "--out", str(out), *SHORT_SITL, "--sitl", "process",
                                          *(["--secure", str(creds)] if sec else [])])
        ep = f"{proto}/{'localhost' if sec else '127.0.0.1'}:{port}"
        procs.start(f"sitl2-{mode}", [sys.executable, "-m", "world.sitl.main", "--id", "2", "--world", ep, "--run", run,
                                      "--mavlink", f"udpin:127.0.0.1:{mav_port}", "-v",
                                      *(["--secure", str(sitl_dir)] if sec else [])])
        stop, forger = threading.Event(), None
        if sec:
            forger = ZenohBus(connect=[f"tls/127.0.0.1:{port}"], extra_config=secure_config(creds, "aircraft-2"),
                              open_timeout_s=30)
            lie = codec.encode(msg.SitlState(run, 2, 1e6, 0.0, 0.0, 2438.4, 0.0, 60.0, 10**6, 0, 10**6))

            def forge():
                while not stop.is_set():
                    forger.publish(keys.sitl_state(run, 2), lie)
                    forged[0] += 1
                    stop.wait(0.01)
            threading.Thread(target=forge, daemon=True).start()
        for i in (1, 2):
            procs.start(f"agent{i}-{mode}", [sys.executable, "-m", "agent.main", "--id", str(i), "--connect", ep,
                                             "--run", run, "-v", *(["--secure", str(creds)] if sec else []),
                                             *(["--autopilot", f"udpout:127.0.0.1:{mav_port}"] if i == 2 else [])])
        try:
            assert procs.wait(w, 900) == 0, procs.logs()
        finally:
            stop.set()
            if forger is not None:
                time.sleep(0.1)
                forger.close()
        runs[mode] = json.loads(out.read_text())
    s, i = runs["secure"], runs["insecure"]
    assert s["status"] == "ok" and s["sitl"]["2"]["guidance_received"] == 150 and s["sitl"]["2"]["guidance_missed"] == 0
    assert s["distributed"]["trajectory_sha256"] == i["distributed"]["trajectory_sha256"]
    assert forged[0] > 50
    log2 = next(p for p in procs.procs if p.name == "agent2-secure").logfile.read_text()
    assert "MAVLink 2 signing" in log2  # found mavlink-2.key in its folder, as the SITL process did
