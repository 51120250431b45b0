"""World and agents on separate "hosts": two Linux network namespaces joined by a veth pair.

The world runs in one namespace (10.231.0.1/30), both agents in the other (10.231.0.2/30); the
namespaces have no other interface than loopback and the veth end, and no route, so every byte goes
over the veth pair and nowhere else. The lock-step run must still equal the in-process run.

Needs root and iproute2 (CI runs as root and installs iproute2). The namespaces and the veth pair
are removed in a finally block.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess

import pytest

from bus_schemas import exit_codes
from tests.dist_util import Procs, metrics_of

pytestmark = pytest.mark.slow  # the quick tier (-m "not slow") leaves these out: docs/contributing.md

SCENARIO = ["--track", "90", "--speed", "120", "--t-cpa", "150", "--duration", "200", "--equipage", "partial"]
WORLD_IP, AGENT_IP, PREFIX = "10.231.0.1", "10.231.0.2", 30
PORT = 7447

if os.geteuid() != 0 and not os.environ.get("CI"):  # in CI (root) this always runs
    pytest.skip("network namespaces need root", allow_module_level=True)


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=30)


@pytest.fixture
def two_hosts():
    assert shutil.which("ip"), "iproute2 (ip) is required"
    tag = f"{os.getpid() % 100000}"
    ns_w, ns_a, if_w, if_a = f"daa-w{tag}", f"daa-a{tag}", f"daaw{tag}", f"daaa{tag}"
    try:
        _ip("netns", "add", ns_w)
        _ip("netns", "add", ns_a)
        _ip("link", "add", if_w, "type", "veth", "peer", "name", if_a)
        _ip("link", "set", if_w, "netns", ns_w)
        _ip("link", "set", if_a, "netns", ns_a)
        for ns, dev, addr in ((ns_w, if_w, WORLD_IP), (ns_a, if_a, AGENT_IP)):
            _ip("-n", ns, "addr", "add", f"{addr}/{PREFIX}", "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")
            _ip("-n", ns, "link", "set", "lo", "up")
        yield ns_w, ns_a, if_w
    finally:
        for ns in (ns_w, ns_a):  # deleting a namespace deletes its end of the veth pair, and so both
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=30)


def test_world_and_agents_in_separate_network_namespaces(two_hosts, tmp_path):
    ns_w, ns_a, if_w = two_hosts
    procs = Procs(tmp_path)
    try:
        ref = procs.reference(tmp_path / "ref.json", SCENARIO)
        out = tmp_path / "dist.json"
        w = procs.world(PORT, out, SCENARIO, run="netns", host=WORLD_IP, prefix=["ip", "netns", "exec", ns_w])
        agents = [procs.agent(i, PORT, run="netns", host=WORLD_IP, prefix=["ip", "netns", "exec", ns_a])
                  for i in (1, 2)]
        assert procs.wait(w, 900) == 0, procs.logs()
        assert procs.wait(ref, 900) == 0, procs.logs()
        for a in agents:
            assert procs.wait(a, 30) == 0, procs.logs()
        dist, inproc = json.loads(out.read_text()), json.loads((tmp_path / "ref.json").read_text())
        assert dist["distributed"]["status"] == "completed"
        assert dist["distributed"]["commands_missed_live"] == 0
        assert metrics_of(dist) == metrics_of(inproc)
        assert dist["distributed"]["trajectory_sha256"] == inproc["trajectory_sha256"]
        # and the traffic did cross the veth pair
        stats = subprocess.run(["ip", "-n", ns_w, "-s", "link", "show", if_w], capture_output=True, text=True,
                               timeout=30).stdout
        rx_bytes = int(stats.split("RX:")[1].split("\n")[1].split()[0])
        assert rx_bytes > 100_000, stats  # 200 ticks of intents and commands
    finally:
        procs.close()


def test_agents_rejoin_after_the_link_is_down_for_6_s(two_hosts, tmp_path):
    """The veth link goes down for 6 s mid-run (twice the 3 s lease): both sides see the other go.
    The agents wait for the world instead of exiting, Zenoh reconnects, the world sends the configs
    again and the run completes, degraded, with the absent intervals; meanwhile the aircraft flew
    their agents' last plans."""
    import time

    from tests.dist_util import wait_for_line

    ns_w, ns_a, if_w = two_hosts
    procs = Procs(tmp_path)
    try:
        out = tmp_path / "dist.json"
        scenario = ["--track", "90", "--speed", "120", "--t-cpa", "150", "--duration", "300", "--equipage", "all"]
        w = procs.world(PORT, out, scenario, run="part", host=WORLD_IP, prefix=["ip", "netns", "exec", ns_w],
                        extra=["--clock", "realtime", "--speed-factor", "5"])
        agents = [procs.agent(i, PORT, run="part", host=WORLD_IP, prefix=["ip", "netns", "exec", ns_a])
                  for i in (1, 2)]
        wait_for_line(w.logfile, "agents ready; running", 120, w)
        time.sleep(8.0)  # 40 s of flight
        _ip("-n", ns_w, "link", "set", if_w, "down")
        time.sleep(6.0)
        _ip("-n", ns_w, "link", "set", if_w, "up")
        assert procs.wait(w, 300) == exit_codes.DEGRADED, procs.logs()  # completed, degraded
        for a in agents:
            assert procs.wait(a, 60) == 0, procs.logs()  # stopped by the world's stop, not "world lost"
            assert "the world is back" in a.logfile.read_text(), procs.logs()
        dist = json.loads(out.read_text())
        assert dist["status"] == "degraded" and "commands_missed" in dist["degraded"]
        assert dist["distributed"]["status"] == "completed"  # it ran to its end
        for ac in ("1", "2"):
            gaps = dist["absent"][ac]
            assert len(gaps) == 1, dist["absent"]
            t0, t1 = gaps[0]
            assert 30.0 < t0 < t1 < 150.0 and t1 - t0 >= 5.0  # the agent left during the 30 s (at 5x) down, and came back
            assert dist["without_command"][ac]["last_plan"] > 0  # flew its last plan meanwhile
        joined = [e for e in dist["events"] if e["kind"] == "agent_joined" and "config sent" in e["detail"]]
        assert len(joined) == 4  # each aircraft: the start, and the rejoin
    finally:
        procs.close()


def test_a_lockstep_clock_pauses_for_a_6_s_partition(two_hosts, tmp_path):
    """The finding: a 6 s outage in a lock-step run dropped both agents after 3 s, and the world flew
    the rest of the run without them in milliseconds (88 ticks). The clock now pauses for the agents
    of the run that are gone, up to --rejoin-wait (60 s): both come back and fly to the end."""
    import time

    from tests.dist_util import wait_for_line

    ns_w, ns_a, if_w = two_hosts
    procs = Procs(tmp_path)
    try:
        out = tmp_path / "dist.json"
        scenario = ["--track", "90", "--speed", "120", "--t-cpa", "150", "--duration", "300", "--equipage", "all"]
        w = procs.world(PORT, out, scenario, run="lspart", host=WORLD_IP, prefix=["ip", "netns", "exec", ns_w],
                        extra=["--progress", "20"])
        agents = [procs.agent(i, PORT, run="lspart", host=WORLD_IP, prefix=["ip", "netns", "exec", ns_a])
                  for i in (1, 2)]
        wait_for_line(w.logfile, "daa-world: t=40 s", 300, w)
        _ip("-n", ns_w, "link", "set", if_w, "down")
        time.sleep(6.0)
        _ip("-n", ns_w, "link", "set", if_w, "up")
        assert procs.wait(w, 300) in (exit_codes.OK, exit_codes.DEGRADED), procs.logs()
        for a in agents:
            assert procs.wait(a, 60) == 0, procs.logs()
        d = json.loads(out.read_text())["distributed"]
        assert d["status"] == "completed" and d["steps"] == 300
        assert d["paused"] and all(p["not_back"] == [] for p in d["paused"]), d["paused"]
        assert sum(p["wall_s"] for p in d["paused"]) >= 2.0  # it waited for them, at most 60 s each time
        assert d["joins"] == {"1": 2, "2": 2}  # each: the start, and the rejoin
        assert d["commands_missed_live"] <= 4  # the tick(s) of the outage itself, not the rest of the run
    finally:
        procs.close()
