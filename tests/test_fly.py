"""`daa fly` end to end against `daa-sitl --on-ground` as the external autopilot (issue 29): the
take-off from the ground (no fix at first, one arm refusal), GUIDED, the 90 deg crossing built where
it is ready, the world on the autopilot's clock; and the failures: no fix, arming refused, silence."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.dist_util import free_port

pytestmark = pytest.mark.slow  # real time at speed-up 10: about 45 s

BIN = Path(sys.executable).parent
RHO_M = 3334.0


def _sitl(port: int, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([str(BIN / "daa-sitl"), "--id", "2", "--on-ground", "--lat", "47.0", "--lon", "8.0",
                             "--alt-ft", "1500", "--heading-deg", "30", "--speed-kt", "48.6", "--model", "J3Cub",
                             "--speed-factor", "10", "--duration", "2000", "--mavlink", f"udpout:127.0.0.1:{port}",
                             *extra], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def _fly(port: int, out: Path, *extra: str, timeout: float = 240.0) -> subprocess.CompletedProcess:
    return subprocess.run([str(BIN / "daa"), "fly", "--autopilot", f"udpin:127.0.0.1:{port}", "--out", str(out),
                           *extra], capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, "PYTHONUNBUFFERED": "1"})


@pytest.fixture
def sitl_proc():
    procs = []

    def start(port, *extra):
        p = _sitl(port, *extra)
        procs.append(p)
        return p
    yield start
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGCONT)
            p.kill()
        p.wait(10)


def test_a_crossing_flown_around_an_autopilot_that_starts_on_the_ground(sitl_proc, tmp_path):
    port, out = free_port(udp=True), tmp_path / "fly.json"
    sitl_proc(port, "--gps-fix-s", "8", "--arm-refusals", "1")
    r = _fly(port, out, "--track", "90", "--duration", "300", "--t-cpa", "150")
    assert r.returncode == 0, r.stdout + r.stderr
    res = json.loads(out.read_text())
    assert res["status"] == "ok" and not res["ldwc"] and not res["nmac"]
    assert res["hmd_m"] > 0.9 * RHO_M  # planned 0 m: it turned away
    ap = res["autopilot"]
    assert ap["clock"] == "autopilot" and 8.0 < ap["speed_up"] < 11.0  # the world followed its clock (x10)
    assert ap["autopilot_s"] == pytest.approx(300.0, abs=0.5) and ap["guidance_sent"] >= 300
    assert "ready at" in r.stdout


def test_no_gps_fix_fails_the_run_and_says_so(sitl_proc, tmp_path):
    port, out = free_port(udp=True), tmp_path / "fly.json"
    sitl_proc(port, "--gps-fix-s", "inf")
    r = _fly(port, out, "--fix-timeout-s", "20", timeout=120)
    assert r.returncode == 1
    assert "no GPS fix within 20 s" in r.stderr
    res = json.loads(out.read_text())
    assert res["status"] == "failed" and "no GPS fix" in res["reason"] and res["steps_flown"] == 0


def test_an_autopilot_that_refuses_to_arm_fails_the_run(sitl_proc, tmp_path):
    port, out = free_port(udp=True), tmp_path / "fly.json"
    sitl_proc(port, "--gps-fix-s", "2", "--arm-refusals", "100")
    r = _fly(port, out, timeout=120)
    assert r.returncode == 1
    assert "refused to arm 5 times" in r.stderr and "Gyros inconsistent" in r.stderr
    assert json.loads(out.read_text())["status"] == "failed"


def test_an_autopilot_that_goes_silent_mid_run_fails_it_with_the_steps_flown(sitl_proc, tmp_path):
    port, out = free_port(udp=True), tmp_path / "fly.json"
    p = sitl_proc(port, "--gps-fix-s", "2")
    fly = subprocess.Popen([str(BIN / "daa"), "fly", "--autopilot", f"udpin:127.0.0.1:{port}", "--out", str(out),
                            "--duration", "600"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t_end = time.monotonic() + 120
    line = ""
    while "ready at" not in line and time.monotonic() < t_end:
        line = fly.stdout.readline()
    assert "ready at" in line
    time.sleep(3.0)  # about 30 s of the autopilot's clock into the run
    p.send_signal(signal.SIGSTOP)  # silent: neither heartbeats nor telemetry
    _, err = fly.communicate(timeout=60)
    assert fly.returncode == 1
    assert "went silent" in err
    res = json.loads(out.read_text())
    assert res["status"] == "failed" and "went silent" in res["reason"] and 5 <= res["steps_flown"] < 600
