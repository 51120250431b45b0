"""Distributed runs: `daa-world` + one `daa-agent` process per aircraft over Zenoh on localhost.

Lock-step runs must give bit-for-bit the in-process run (metrics, drawn delays and a SHA-256 of
the true trajectories and commands); a killed agent is seen leaving and the run still finishes and
is scored; a restarted agent rejoins; six aircraft run in both clocks. Encounters are short
(planned CPA at 150 s of 200 s) to keep the suite lean on two cores.
"""
from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from tests.dist_util import PY, Procs, free_port, metrics_of, wait_for_line
from bus_schemas import exit_codes

pytestmark = pytest.mark.slow  # the quick tier (-m "not slow") leaves these out: docs/contributing.md

EXIT_DEGRADED = exit_codes.DEGRADED

SHORT = ["--track", "90", "--speed", "120", "--t-cpa", "150", "--duration", "200"]
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def procs(tmp_path):
    p = Procs(tmp_path)
    yield p
    p.close()


def _distributed_equals_inprocess(procs: Procs, tmp_path: Path, scenario: list[str], n: int, run: str):
    port, out, ref = free_port(), tmp_path / "dist.json", tmp_path / "ref.json"
    r = procs.reference(ref, scenario)  # in parallel with the distributed run
    w = procs.world(port, out, scenario, run=run)
    for i in range(1, n + 1):
        procs.agent(i, port, run=run)
    assert procs.wait(w, 900) == 0, procs.logs()
    assert procs.wait(r, 900) == 0, procs.logs()
    dist, inproc = json.loads(out.read_text()), json.loads(ref.read_text())
    d = dist["distributed"]
    assert d["status"] == "completed" and d["commands_missed_live"] == 0 and d["commands_late"] == 0, d
    assert d["decode_rejected"] == {}
    assert metrics_of(dist) == metrics_of(inproc)
    assert d["trajectory_sha256"] == inproc["trajectory_sha256"]
    assert dist["settings"]["name"] == inproc["scenario"]
    for k in inproc["solve_time_s"]:  # every aircraft decided at every tick
        assert dist["solve_time_s"][k]["n"] == inproc["solve_time_s"][k]["n"]
    kinds = [e["kind"] for e in dist["events"]]
    assert kinds.count("agent_joined") == n and "agent_left" not in kinds and "command_missed" not in kinds
    # the agents exit on the world's stop
    for p in procs.procs:
        if p.name.startswith("agent"):
            assert procs.wait(p, 30) == 0, procs.logs()
    return dist


def test_lockstep_equals_inprocess_partial(procs, tmp_path):
    _distributed_equals_inprocess(procs, tmp_path, [*SHORT, "--equipage", "partial"], 2, "eqpartial")


def test_lockstep_equals_inprocess_all_equipped(procs, tmp_path):
    _distributed_equals_inprocess(procs, tmp_path, [*SHORT, "--equipage", "all"], 2, "eqall")


def _start(procs, tmp_path, run, scenario=SHORT + ["--equipage", "partial"], n=2, extra=()):
    port, out = free_port(), tmp_path / "dist.json"
    w = procs.world(port, out, scenario, run=run, extra=["--progress", "10", *extra])
    agents = {i: procs.agent(i, port, run=run) for i in range(1, n + 1)}
    return port, out, w, agents


def test_killed_agent_is_seen_leaving_and_the_run_is_scored(procs, tmp_path):
    # the lock-step clock waits 3 s (--rejoin-wait) for the agent to come back, then flies on without it
    port, out, w, agents = _start(procs, tmp_path, "kill", extra=["--rejoin-wait", "3"])
    wait_for_line(w.logfile, "t=20 s", 300, w)
    agents[2].send_signal(signal.SIGKILL)  # the equipped aircraft's agent dies mid-run
    t_kill = time.monotonic()
    assert procs.wait(w, 300) == EXIT_DEGRADED, procs.logs()  # finished and scored, but not clean
    res = json.loads(out.read_text())
    assert res["status"] == "degraded" and "commands_missed" in res["degraded"]
    left = [e for e in res["events"] if e["kind"] == "agent_left"]
    assert [e["ac_id"] for e in left] == [2] and left[0]["t"] >= 20.0
    assert res["absent"] == {"2": [[left[0]["t"], 200.0]]}  # in the headline, not only in the events
    assert res["without_command"]["2"]["last_plan"] + res["without_command"]["2"]["wings_level"] == 200 - left[0]["t"]
    d = res["distributed"]
    assert d["status"] == "completed" and d["steps"] == 200  # the whole run, scored
    assert res["hmd_m"] > 0 and set(res["hmd_by_pair"]) == {"1-2"}
    missed = [e for e in res["events"] if e["kind"] == "command_missed"]
    assert missed and all(e["ac_id"] == 2 and "(no agent)" in e["detail"] for e in missed)
    assert d["commands_missed_live"] == 0  # the world did not wait for the dead agent's commands
    (pause,) = d["paused"]  # but its clock waited for the agent to come back, once, 3 s
    assert pause["not_back"] == [2] and 2.5 < pause["wall_s"] < 10.0
    assert res["solve_time_s"]["1"]["n"] == 200
    assert len(missed) + res["solve_time_s"]["2"]["n"] == 200
    assert procs.wait(agents[1], 30) == 0
    assert time.monotonic() - t_kill < 200


def test_restarted_agent_rejoins(procs, tmp_path):
    """Real-time clock at 5x (in lock-step the world would rush through the ticks without it)."""
    port, out, w, agents = _start(procs, tmp_path, "rejoin", extra=["--clock", "realtime", "--speed-factor", "5"])
    wait_for_line(w.logfile, "t=20 s", 300, w)
    agents[2].send_signal(signal.SIGKILL)
    wait_for_line(w.logfile, "aircraft 2: agent left", 10, w)
    again = procs.agent(2, port, run="rejoin", name="agent2-again")
    assert procs.wait(w, 300) == EXIT_DEGRADED, procs.logs()
    res = json.loads(out.read_text())
    assert res["status"] == "degraded" and "commands_missed" in res["degraded"]
    d = res["distributed"]
    assert d["status"] == "completed" and d["steps"] == 200 and d["joins"] == {"1": 1, "2": 2}
    kinds = [(e["kind"], e["ac_id"]) for e in res["events"]]
    assert kinds.count(("agent_joined", 2)) == 2 and kinds.count(("agent_left", 2)) == 1
    assert ("agent_joined", 2) in kinds[kinds.index(("agent_left", 2)):]  # joined again after it left
    orphan = [e["t"] for e in res["events"] if e["kind"] == "command_missed" and "(no agent)" in e["detail"]]
    assert orphan and min(orphan) >= 20.0 and max(orphan) < 150.0  # commands again after the rejoin
    (gap,) = res["absent"]["2"]
    assert gap[0] >= 20.0 and gap[0] < gap[1] < 150.0  # the absent interval, closed by the rejoin
    assert procs.wait(again, 30) == 0 and procs.wait(agents[1], 30) == 0


def test_ids_handed_out_at_join_fly_every_aircraft_once(procs, tmp_path):
    """Three `--id auto` agents for two aircraft: each aircraft gets one, the run is the in-process
    run bit for bit, and the third agent is told there is no aircraft left (exit 4, NO_AGENTS)."""
    port, out, ref = free_port(), tmp_path / "dist.json", tmp_path / "ref.json"
    scen = [*SHORT, "--equipage", "all"]
    r = procs.reference(ref, scen)
    w = procs.world(port, out, scen, run="auto")
    agents = [procs.agent("auto", port, run="auto", name=f"auto{k}") for k in range(3)]
    assert procs.wait(w, 900) == 0, procs.logs()
    assert procs.wait(r, 900) == 0, procs.logs()
    dist, inproc = json.loads(out.read_text()), json.loads(ref.read_text())
    assert dist["distributed"]["joins"] == {"1": 1, "2": 1}
    assert dist["distributed"]["trajectory_sha256"] == inproc["trajectory_sha256"]
    handed = sorted(e["ac_id"] for e in dist["events"] if e["kind"] == "info" and "handed out" in e["detail"])
    assert handed == [1, 2]
    codes = sorted(procs.wait(a, 60) for a in agents)
    assert codes == [0, 0, exit_codes.NO_AGENTS], procs.logs()
    surplus = next(a for a in agents if a.returncode == exit_codes.NO_AGENTS)
    assert "no aircraft left to fly" in surplus.logfile.read_text()
    flown = sorted(int(a.logfile.read_text().split("handed out aircraft ")[1].split()[0])
                   for a in agents if a.returncode == 0)
    assert flown == [1, 2]


@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
def test_six_aircraft_circle(procs, tmp_path, clock):
    """scenarios/circle6.toml, every aircraft constrained against its five neighbours, 30 s of it."""
    extra = ["--clock", clock] + (["--speed-factor", "2"] if clock == "realtime" else [])
    port, out, w, agents = _start(procs, tmp_path, f"circle{clock}", ["--scenario", "scenarios/circle6.toml",
                                                                        "--duration", "30"], n=6, extra=extra)
    assert procs.wait(w, 600) == 0, procs.logs()
    res = json.loads(out.read_text())
    d = res["distributed"]
    assert d["status"] == "completed" and d["steps"] == 30 and d["clock"] == clock
    assert len(res["hmd_by_pair"]) == 15 and res["hmd_m"] > 5000.0  # still far apart at 30 s
    assert d["joins"] == {str(i): 1 for i in range(1, 7)}
    for i in range(1, 7):
        assert res["solve_time_s"][str(i)]["n"] > 0
    if clock == "lockstep":
        assert d["commands_missed_live"] == 0
        assert all(res["solve_time_s"][str(i)]["n"] == 30 for i in range(1, 7))
    for a in agents.values():
        assert procs.wait(a, 30) == 0


def test_console_scripts_and_bad_input(tmp_path):
    import subprocess

    bindir = Path(PY).parent
    for script in ("daa-world", "daa-agent"):
        exe = bindir / script
        assert exe.exists(), f"{exe} not installed"
        assert subprocess.run([str(exe), "--help"], capture_output=True, timeout=60).returncode == 0
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\n[[aircraft]]\nid = 1\n')
    r = subprocess.run([str(bindir / "daa-world"), "--scenario", str(bad)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "aircraft" in r.stderr
    r = subprocess.run([str(bindir / "daa-world"), "--logic", "nope"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2


def test_world_gives_up_when_agents_do_not_join(procs, tmp_path):
    """Only aircraft 1's agent comes: the world gives up (exit 4), and that agent, whose run never
    started, exits non-zero too (it used to exit 0)."""
    port = free_port()
    w = procs.world(port, tmp_path / "x.json", SHORT, run="nojoin", extra=["--join-timeout", "8"])
    a1 = procs.agent(1, port, run="nojoin")
    assert procs.wait(w, 60) == exit_codes.NO_AGENTS
    assert "no agent for aircraft [2]" in w.logfile.read_text()
    assert procs.wait(a1, 30) == exit_codes.FAILED, procs.logs()


def test_interrupted_world_writes_partial_results(procs, tmp_path):
    port, out, w, agents = _start(procs, tmp_path, "interrupt")
    wait_for_line(w.logfile, "t=10 s", 300, w)
    w.send_signal(signal.SIGTERM)
    assert procs.wait(w, 60) == 130
    res = json.loads(out.read_text())
    assert res["distributed"]["status"] == "interrupted" and 10 <= res["distributed"]["steps"] < 200
    assert any(e["kind"] == "run_aborted" for e in res["events"])
    for a in agents.values():  # the agents got the abort: their run did not end, they say so
        assert procs.wait(a, 30) == exit_codes.FAILED
        assert "the world aborted the run" in a.logfile.read_text()


def test_circle6_file_is_the_circle_encounter_and_toml_round_trips(tmp_path):
    import math

    from world.grid import circle_encounter, paper_encounter
    from world.scenario import dump_toml, load_scenario

    sc = load_scenario(ROOT / "scenarios" / "circle6.toml")
    assert sc == circle_encounter(6, 15_000.0, 120.0, duration=600.0, name="circle6")
    assert len(sc.aircraft) == 6 and all(a.equipped and a.speed_kt == 120.0 for a in sc.aircraft)
    for a in sc.aircraft:  # on the 15 km circle, heading through the centre to the antipode
        assert math.hypot(a.x_m, a.y_m) == pytest.approx(15_000.0)
        t_c = 15_000.0 / a.speed
        assert math.hypot(a.x_m + a.speed * t_c * math.cos(a.sigma), a.y_m + a.speed * t_c * math.sin(a.sigma)) \
            == pytest.approx(0.0, abs=1e-6)
    for s in (sc, paper_encounter(135, 140, "all", delay=4.5, seed=3, logic_settings={"r": 2.5})):
        f = tmp_path / f"{s.name}.toml"
        f.write_text(dump_toml(s))
        assert load_scenario(f) == s


def test_a_second_agent_for_an_aircraft_is_refused_and_the_first_keeps_it(procs, tmp_path):
    """Two `daa-agent --id 2` at once: the world keeps the session that commanded first, refuses the
    other's commands, records it, and tells it (it exits 1); the run is the in-process run."""
    # 2400 s simulated: several times the 3 s (agent.main.DUPLICATE_AFTER_S) a twin that never got a
    # config takes to give up, on a fast machine too (600 s ran in 2.9 s here, and both twins exited 0)
    scenario = ["--track", "90", "--speed", "120", "--equipage", "partial", "--duration", "2400"]
    port, out, ref = free_port(), tmp_path / "dist.json", tmp_path / "ref.json"
    r = procs.reference(ref, scenario)
    w = procs.world(port, out, scenario, run="dup")
    procs.agent(1, port, run="dup")
    twins = [procs.agent(2, port, run="dup", name="agent2a"), procs.agent(2, port, run="dup", name="agent2b")]
    assert procs.wait(w, 300) == 0, procs.logs()
    codes = sorted(procs.wait(p, 30) for p in twins)
    assert codes == [0, 1], procs.logs()
    refused = next(p for p in twins if p.returncode == 1)
    assert "already has an agent" in refused.logfile.read_text()
    # Zenoh merges the twins' tokens: either both got the config and the world refused the later
    # one's commands, or only one did and the other noticed the run going on without it
    res = json.loads(out.read_text())
    assert res["status"] == "ok" and res["distributed"]["agents_refused"] == {"2": 1}
    assert [e["ac_id"] for e in res["events"] if e["kind"] == "agent_refused"] == [2]
    assert procs.wait(r, 300) == 0
    assert metrics_of(res) == metrics_of(json.loads(ref.read_text()))  # the refused one never steered


def test_world_and_agents_record_their_own_files_and_they_merge(procs, tmp_path):
    """`daa-world --record` and `daa-agent --record`: one file per process, same recording id (the
    run id); `daa merge-recordings` joins them; read back with Rerun's reader, the world's and both
    agents' entities are there, sample for sample."""
    from typer.testing import CliRunner

    from bus_schemas import rerun_layout as L
    from daa.cli import app
    from tests.test_recording import load, series

    run = "recorded"
    port, out = free_port(), tmp_path / "dist.json"
    files = {"world": tmp_path / "world.rrd", 1: tmp_path / "ac1.rrd", 2: tmp_path / "ac2.rrd"}
    w = procs.world(port, out, [*SHORT, "--equipage", "all"], run=run,
                    extra=["--record", str(files["world"])])
    agents = [procs.agent(i, port, run=run, extra=["--record", str(files[i])]) for i in (1, 2)]
    assert procs.wait(w, 300) == 0, procs.logs()
    for a in agents:
        assert procs.wait(a, 30) == 0, procs.logs()
    res = json.loads(out.read_text())
    for f in files.values():
        assert load(f)[0].recording_id == run
    merged = tmp_path / "merged.rrd"
    r = CliRunner().invoke(app, ["merge-recordings", str(merged), *map(str, files.values())])
    assert r.exit_code == 0, r.output
    store, rec = load(merged)
    assert (store.application_id, store.recording_id) == (L.APPLICATION_ID, run)
    steps = res["distributed"]["steps"]
    t, sep = series(rec, L.separation("1-2"))
    assert len(t) == steps + 1 and t[-1] == steps  # the world: every sample, k = 0..T
    assert abs(sep.min() - res["hmd_m"]) < 200.0  # sampled every second, the HMD between samples
    for i in (1, 2):
        ts, sent = series(rec, L.command_sent(i))  # the agent: every decision
        assert len(ts) == steps
        ti, issued = series(rec, L.command_issued(i))  # the world's view of the same commands
        np.testing.assert_allclose(sent, issued, atol=1e-12)
        assert "/" + L.plan(i) in rec  # each agent's plan, which only the agent knows


def test_lockstep_run_completes_through_lost_delayed_and_duplicated_messages(procs, tmp_path):
    """5 % of every message lost, 0-400 ms of delay (so also reordered) and 5 % duplicated, on every
    key the world and both agents publish. The lock-step run completes; every command an agent
    lost is a counted miss of the world's; duplicates and late arrivals do not break it."""
    port, out = free_port(), tmp_path / "faulty.json"
    faults = "drop=0.05,delay=0.2,dup=0.05,seed={}"
    scenario = ["--track", "90", "--speed", "120", "--t-cpa", "60", "--duration", "90", "--equipage", "all"]
    w = procs.world(port, out, scenario, run="faulty", extra=["--deadline", "1", "--faults", faults.format(0)])
    agents = [procs.agent(i, port, run="faulty", extra=["--faults", faults.format(i), "--rejoin-timeout", "3"])
              for i in (1, 2)]
    assert procs.wait(w, 600) in (0, EXIT_DEGRADED), procs.logs()
    for a in agents:
        procs.wait(a, 60)  # 0 on the world's stop; 1 if that one message was the one lost
    dist = json.loads(out.read_text())
    assert dist["distributed"]["status"] == "completed"
    published = dist["distributed"]["faults"]["published"]
    assert published["percept"]["dropped"] > 0 and published["percept"]["duplicated"] > 0  # faults did happen
    missed = {}
    for e in dist["events"]:
        if e["kind"] == "command_missed":
            missed[e["ac_id"]] = missed.get(e["ac_id"], 0) + 1
    assert sum(missed.values()) == dist["commands_missed"]
    for i, a in zip((1, 2), agents):
        line = [ln for ln in a.logfile.read_text().splitlines() if "faults injected:" in ln]
        assert line, procs.logs()
        lost = json.loads(line[-1].split("faults injected:", 1)[1]).get("cmd", {}).get("dropped", 0)
        assert missed.get(i, 0) >= lost, (i, missed, lost)  # each lost command was noticed as a miss
    assert dist["solve_time_s"]["1"]["n"] > 45 and dist["solve_time_s"]["2"]["n"] > 45  # they did decide


def test_a_lost_command_is_recovered_by_the_percept_again_and_the_run_equals_in_process(procs, tmp_path):
    """Lock-step: the MPC agent loses 15 % of what it publishes (its commands among them). The world,
    with no command after RESEND_AFTER_S, publishes the percept again; the agent answers the tick it
    has decided with the same command, not a second decision. So no command is missed, and the
    trajectories are the in-process run's to the last bit (its lost intents are read by nobody: the
    other aircraft flies its route blind)."""
    scenario = ["--track", "90", "--speed", "120", "--t-cpa", "60", "--duration", "90", "--equipage", "partial"]
    port, out, ref = free_port(), tmp_path / "dist.json", tmp_path / "ref.json"
    r = procs.reference(ref, scenario)
    w = procs.world(port, out, scenario, run="resend")
    agents = {1: procs.agent(1, port, run="resend"),
              2: procs.agent(2, port, run="resend", extra=["--faults", "drop=0.15,seed=3", "-v"])}
    assert procs.wait(w, 600) == 0, procs.logs()
    assert procs.wait(r, 600) == 0, procs.logs()
    assert procs.wait(agents[2], 60) in (0, 1)  # 1 if its acknowledgement of the stop was the one lost
    dist, inproc = json.loads(out.read_text()), json.loads(ref.read_text())
    d = dist["distributed"]
    line = [ln for ln in agents[2].logfile.read_text().splitlines() if "faults injected:" in ln]
    lost = json.loads(line[-1].split("faults injected:", 1)[1]).get("cmd", {}).get("dropped", 0)
    assert lost > 0 and d["percepts_resent"] >= lost  # commands were lost, and each tick asked again
    answered = [ln for ln in agents[2].logfile.read_text().splitlines() if "ticks answered again" in ln]
    assert answered and int(answered[-1].split(" ticks answered again")[0].rsplit(", ", 1)[-1]) > 0
    assert d["commands_missed_live"] == 0 and "command_missed" not in [e["kind"] for e in dist["events"]]
    assert d["trajectory_sha256"] == inproc["trajectory_sha256"] and metrics_of(dist) == metrics_of(inproc)


def test_an_agent_says_what_it_waits_for(procs, tmp_path):
    """Nothing to connect to: it names the endpoint and how long it tries; connected to a world of
    another run: it says it has no config and keeps waiting."""
    port = free_port()
    lone = procs.agent(1, port, run="nobody", name="lone", extra=["--connect-timeout", "2"])
    assert lone.wait(30) == 1
    text = lone.logfile.read_text()
    assert f"connecting to tcp/127.0.0.1:{port} for run 'nobody', up to 2 s" in text
    w = procs.world(port, tmp_path / "dist.json", SHORT + ["--equipage", "partial"], run="theirs")
    a = procs.agent(1, port, run="mine")
    wait_for_line(a.logfile, "waiting for the world of run 'mine'", 30, a)
    assert "it keeps waiting until the world starts" in a.logfile.read_text()
    for p in (a, w):
        p.send_signal(signal.SIGINT)


def test_traffic_entering_and_leaving_runs_distributed_as_in_process(procs, tmp_path):
    """Random traffic (world.traffic) in lock-step: the aircraft not yet entered, or gone from the
    airspace, are not waited for nor counted as missing, and the run equals the in-process one."""
    from world.scenario import dump_toml
    from world.traffic import TrafficSpec, traffic_scenario

    sc, _ = traffic_scenario(TrafficSpec(300.0, seed=2, radius_nm=6.0, duration_s=200.0, logic="mvp"))
    assert sum(a.enter_s > 0 for a in sc.aircraft) >= 2
    f = tmp_path / "traffic.toml"
    f.write_text(dump_toml(sc))
    dist = _distributed_equals_inprocess(procs, tmp_path, ["--scenario", str(f)], len(sc.aircraft), "traffic")
    flights = dist["flights"]
    assert any(v["enter_t"] > 0 for v in flights.values())
    assert any(v["exit_t"] < 200 for v in flights.values())  # one left the airspace
    for k, v in flights.items():  # it decided only while it flew
        assert dist["solve_time_s"][k]["n"] == v["exit_t"] - v["enter_t"]
