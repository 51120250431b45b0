"""A logic a user brings: examples/daa-geometric, installed with pip as a package of its own, flies
in `daa run`, in `daa table` (its rows in the table) and as `daa-agent` processes in a distributed
run, with no change to this project.

The package is installed with ``pip install --target`` into the test's folder (offline: no build
isolation) and put on PYTHONPATH of the processes started here, so the project's environment is
left as it was.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.dist_util import Procs, free_port

pytestmark = pytest.mark.slow  # the quick tier (-m "not slow") leaves these out: docs/contributing.md

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "daa-geometric"
BIN = Path(sys.executable).parent
SHORT = ["--track", "90", "--speed", "120", "--t-cpa", "150", "--duration", "200"]


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    target = tmp_path_factory.mktemp("plugin-site")
    r = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
                        "--no-index", "--target", str(target), str(EXAMPLE)], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert (target / "daa_geometric").is_dir()
    return target


@pytest.fixture
def env(site, monkeypatch):
    monkeypatch.setenv("PYTHONPATH", str(site))
    return dict(os.environ, PYTHONUNBUFFERED="1")


def _daa(args, env, timeout=600):
    return subprocess.run([str(BIN / "daa"), *args], capture_output=True, text=True, env=env, cwd=ROOT,
                          timeout=timeout)


def test_it_is_listed_with_its_package_and_settings(env):
    r = _daa(["logics"], env)
    assert r.returncode == 0, r.stderr
    line = next(ln for ln in r.stdout.splitlines() if ln.split()[:1] == ["geometric"])
    assert "daa-geometric==0.1.0" in line
    r = _daa(["logics", "--settings", "geometric"], env)
    assert r.returncode == 0 and "protected_radius_m" in r.stdout and "3333.6" in r.stdout, r.stdout
    # without the package on the path the name is unknown, and said so
    r = _daa(["run", "--logic", "geometric"], dict(env, PYTHONPATH=""))
    assert r.returncode == 2 and "unknown logic 'geometric'" in r.stderr


def test_it_flies_daa_run_and_its_settings_are_checked(env, tmp_path):
    out = tmp_path / "run.json"
    r = _daa(["run", "--logic", "geometric", "--set", "protected_radius_m=4000", "--out", str(out)], env)
    assert r.returncode == 0, r.stderr
    assert "logic=geometric  policy=common" in r.stdout
    res = json.loads(out.read_text())
    assert res["settings"]["logic"] == "geometric"
    assert res["settings"]["logic_settings"] == {"protected_radius_m": 4000.0, "lookahead_s": 120.0,
                                                 "heading_gain": 0.05}
    # it avoided (a route follower would fly through the planned HMD of 0 m) and came back
    assert not res["ldwc"] and res["hmd_m"] > 3300.0 and 0.0 < res["afd_m"] < 5000.0
    r = _daa(["run", "--logic", "geometric", "--set", "protected_radius_m=-1"], env)
    assert r.returncode == 2 and "protected_radius_m" in r.stderr
    r = _daa(["run", "--logic", "geometric", "--set", "horizon=200"], env)
    assert r.returncode == 2 and "horizon" in r.stderr


def test_it_has_its_rows_in_daa_table(env, tmp_path):
    out = tmp_path / "table"
    r = _daa(["table", "--rows", "auto-nosens-partial", "--logic", "geometric,mpc", "--encounters", "90/120,180/120",
              "--t-cpa", "150", "--duration", "300", "--workers", "1", "--out", str(out)], env, timeout=900)
    assert r.returncode == 0, r.stdout + r.stderr
    head = (out / "table.md").read_text().splitlines()[0]
    assert "geometric LDWC %" in head and "mpc LDWC %" in head
    runs = [json.loads(ln) for ln in (out / "runs.jsonl").read_text().splitlines()]
    mine = [x for x in runs if x["spec"]["logic"] == "geometric"]
    assert len(mine) == 2 and all("|package=daa-geometric==0.1.0" in x["key"] for x in mine)
    assert all(x["settings"]["logic"] == "geometric" and x["settings"]["logic_settings"]["lookahead_s"] == 120.0
               for x in mine)
    settings = json.loads((out / "table.json").read_text())["settings"]
    assert settings["logics"]["geometric"]["settings"]["protected_radius_m"] == pytest.approx(3333.6)


@pytest.mark.parametrize("who", ["world", "agent"])
def test_it_flies_as_distributed_agents(env, tmp_path, who):
    """``world``: daa-world --logic geometric configures both aircraft with it. ``agent``: the world
    flies its default (mpc, AC2 equipped) and AC2's agent brings its own, daa-agent --logic geometric.
    Either way the lock-step run is the in-process run of the logic, bit for bit."""
    procs = Procs(tmp_path)
    try:
        port, out, ref = free_port(), tmp_path / "dist.json", tmp_path / "ref.json"
        eq = "all" if who == "world" else "partial"
        r = procs.reference(ref, [*SHORT, "--equipage", eq, "--logic", "geometric"])
        w = procs.world(port, out, [*SHORT, "--equipage", eq, *(["--logic", "geometric"] if who == "world" else [])],
                        run="plugin")
        agents = [procs.agent(i, port, run="plugin",
                              extra=["--logic", "geometric"] if (who, i) == ("agent", 2) else []) for i in (1, 2)]
        assert procs.wait(w, 600) == 0, procs.logs()
        assert procs.wait(r, 600) == 0, procs.logs()
        for a in agents:
            assert procs.wait(a, 60) == 0, procs.logs()
        dist, inproc = json.loads(out.read_text()), json.loads(ref.read_text())
        assert dist["distributed"]["trajectory_sha256"] == inproc["trajectory_sha256"]
        if who == "world":
            assert dist["settings"]["logic"] == "geometric"
            assert dist["distributed"]["agent_logics"] == {"1": "geometric", "2": "geometric"}
            assert inproc["afd_by_aircraft"]["1"] > 0.0 and inproc["afd_by_aircraft"]["2"] > 0.0  # both avoided
        else:
            assert dist["settings"]["logic"] == "mpc"  # what the world configured, and what was flown:
            assert dist["distributed"]["agent_logics"] == {"1": "none", "2": "geometric"}
            assert any(e["kind"] == "info" and "its own logic geometric" in e["detail"] for e in dist["events"])
    finally:
        procs.close()


def test_an_agent_cannot_equip_an_unequipped_aircraft(env, tmp_path):
    procs = Procs(tmp_path)
    try:
        port, out = free_port(), tmp_path / "dist.json"
        w = procs.world(port, out, [*SHORT, "--join-timeout", "20"], run="noequip")
        a1 = procs.agent(1, port, run="noequip", extra=["--logic", "geometric"])
        assert procs.wait(a1, 60) == 1, procs.logs()
        assert "cannot equip it" in a1.logfile.read_text()
        assert procs.wait(w, 60) == 4, procs.logs()  # aircraft 1 never had a ready agent
    finally:
        procs.close()
