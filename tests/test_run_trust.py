"""No run that was tampered with or broken ends as if it were fine (issue 27): events bound to the
aircraft of their key, one session per aircraft from its acknowledgement, a run epoch that keeps
two starts of a world apart, failed decisions said at once, a stop repeated until acknowledged,
the wait for logics that are still building.

The world and the agents meet here on a Zenoh router on localhost (no processes), except where a
test replays a finding end to end with `daa-world` / `daa-agent` processes.
"""
from __future__ import annotations

import dataclasses
import json
import threading
import time


from agent.node import AgentNode
from agent.session import DistributedAgentNode
from bus_schemas import codec, exit_codes, keys
from bus_schemas import messages as msg
from bus_schemas.bus import InMemoryBus
from tests.dist_util import free_port, Procs, until as _until
from world.engine import World
from world.grid import paper_encounter
from world.session import DistributedWorld
import pytest

pytestmark = pytest.mark.slow  # the quick tier (-m "not slow") leaves these out: docs/contributing.md

SHORT = ["--track", "90", "--speed", "120", "--t-cpa", "60", "--duration", "90"]



def _event(run, ac, kind, detail):
    return codec.encode(msg.Event(run, 0.0, kind, ac, detail))


def test_an_agents_event_counts_for_the_aircraft_of_its_key_only(pair):
    """Aircraft 1's key cannot acknowledge for aircraft 2, nor give up for it; the world's own events
    key is not read by the world at all (an agent may not write it: tests/test_security.py)."""
    router, client = pair
    run = "bound"
    dw = DistributedWorld(router, paper_encounter(90, 120, duration=10.0), run)
    tok = client.declare_token(keys.alive(run, 2))
    try:
        assert _until(lambda: 2 in dw.alive)
        ack2 = msg.ack_detail("mpc", "forger")
        client.publish(keys.agent_events(run, 1), _event(run, 2, "agent_joined", ack2))
        client.publish(keys.agent_events(run, 1), _event(run, 2, "agent_gave_up", "session=x"))
        client.publish(keys.events(run), _event(run, 2, "agent_joined", ack2))
        assert _until(lambda: dw.stats.snapshot().get("Event.ac_id: not the aircraft of its key") == 2)
        time.sleep(0.3)
        assert 2 not in dw.ready and not dw.world.events[1:]  # only its join; no refusal recorded
        # on its own key, the acknowledgement counts (without --secure nothing proves more than that)
        client.publish(keys.agent_events(run, 2), _event(run, 2, "agent_joined", ack2))
        assert _until(lambda: 2 in dw.ready) and dw.node.owner[2] == "forger"
    finally:
        tok.undeclare()
        dw.close()


def test_a_second_session_acknowledging_an_aircraft_is_refused_and_told(pair):
    router, client = pair
    run = "second"
    dw = DistributedWorld(router, paper_encounter(90, 120, duration=10.0), run)
    told = []
    sub = client.subscribe(keys.events(run), lambda k, p: told.append(codec.decode(p, msg.Event)))
    tok = client.declare_token(keys.alive(run, 2))
    try:
        assert _until(lambda: 2 in dw.alive)
        client.publish(keys.agent_events(run, 2), _event(run, 2, "agent_joined", msg.ack_detail("mpc", "first")))
        assert _until(lambda: 2 in dw.ready)
        client.publish(keys.agent_events(run, 2), _event(run, 2, "agent_joined", msg.ack_detail("mpc", "twin")))
        assert _until(lambda: any(e.kind == "agent_refused" and e.detail == "session=twin" for e in told))
        assert dw.node.owner[2] == "first" and dw.node.refused_sessions[2] == {"twin"}
        assert any(e["kind"] == "agent_refused" for e in dw.world.events)
    finally:
        sub.undeclare()
        tok.undeclare()
        dw.close()


def _configured_agent(client, run, epoch, ac=2):
    node = DistributedAgentNode(client, run, ac)
    cfg = dataclasses.replace(World(paper_encounter(90, 120, "all", duration=30.0), run).agent_config(ac),
                              epoch=epoch, clock=msg.ClockSettings("lockstep", 1.0))
    return node, cfg


def test_a_world_started_again_is_a_new_run_flown_afresh(pair):
    """The finding: a world killed and started again within the agents' rejoin window was taken for
    the old one (every MPC decision then failed, 10 s a tick, and the aircraft flew into an NMAC).
    Now each start has its epoch: the agent builds a new logic, takes only that epoch's percepts,
    intents and stop."""
    router, client = pair
    run = "restart"
    node, cfg = _configured_agent(client, run, epoch=11)
    cmds = []
    sub = router.subscribe(keys.cmd(run, 2), lambda k, p: cmds.append(codec.decode(p, msg.Command)))
    try:
        time.sleep(0.3)
        router.publish(keys.config(run, 2), codec.encode(cfg))
        assert _until(lambda: node.core is not None)
        first = node.core
        w = World(paper_encounter(90, 120, "all", duration=30.0), run)
        for _ in range(5):  # the first run flies 5 ticks
            w.epoch = 11
            router.publish(keys.percept(run, 2), codec.encode(w.percept(2)))
            assert _until(lambda: len(cmds) == w.k + 1)
            w.step({})
        # the new world: same scenario, a new epoch; its config, then its percepts from t = 0
        router.publish(keys.config(run, 2), codec.encode(dataclasses.replace(cfg, epoch=22)))
        assert _until(lambda: node.core is not first and node._config.epoch == 22)
        assert node.core.logic is not first.logic
        old = World(paper_encounter(90, 120, "all", duration=30.0), run)
        old.epoch = 11
        router.publish(keys.percept(run, 2), codec.encode(old.percept(2)))  # a late one of the first run
        assert _until(lambda: node.stats.snapshot().get("Percept.epoch: another run") == 1)
        new = World(paper_encounter(90, 120, "all", duration=30.0), run)
        new.epoch = 22
        n = len(cmds)
        router.publish(keys.percept(run, 2), codec.encode(new.percept(2)))
        assert _until(lambda: len(cmds) == n + 1)
        assert cmds[-1].t == 0.0 and not cmds[-1].status.startswith(msg.DECISION_FAILED)
        # a stop of the first run does not end the second
        router.publish(keys.control(run), codec.encode(msg.RunControl(run, "stop", 30.0, 1.0, 0, 11)))
        assert _until(lambda: node.stats.snapshot().get("RunControl.epoch: another run") == 1)
        assert not node.stop.is_set()
        router.publish(keys.control(run), codec.encode(msg.RunControl(run, "stop", 30.0, 1.0, 0, 22)))
        assert _until(lambda: node.stop.is_set()) and node.stop_reason == "stop"
    finally:
        sub.undeclare()
        node.close()


def test_a_config_changed_within_a_run_is_refused_and_reported(pair):
    """Without --secure any process can publish a config: a forged one mid-run (another logic,
    another route) is refused by the agent, which keeps its logic, and reported to the world."""
    router, client = pair
    run = "forged"
    node, cfg = _configured_agent(client, run, epoch=5)
    reports = []
    sub = router.subscribe(keys.agent_events(run, 2), lambda k, p: reports.append(codec.decode(p, msg.Event)))
    try:
        time.sleep(0.3)
        router.publish(keys.config(run, 2), codec.encode(cfg))
        assert _until(lambda: node.core is not None)
        core = node.core
        forged = dataclasses.replace(cfg, logic="acasxu", policy="common", settings={"tau_index": 0, "multi_threat": "sum"},
                                     route=[msg.Waypoint(9e4, 9e4, 0.0)])
        router.publish(keys.config(run, 2), codec.encode(forged))
        assert _until(lambda: any(e.kind == "config_conflict" for e in reports))
        assert node.core is core and node.core.cfg.logic == "mpc"
    finally:
        sub.undeclare()
        node.close()


def test_the_world_marks_a_reported_config_conflict_degraded(pair):
    router, client = pair
    run = "conflict"
    dw = DistributedWorld(router, paper_encounter(90, 120, duration=10.0), run)
    try:
        time.sleep(0.3)
        client.publish(keys.agent_events(run, 2), _event(run, 2, "config_conflict", "a different config"))
        assert _until(lambda: any(e["kind"] == "config_conflict" for e in dw.world.events))
        for _ in range(10):
            dw.world.step({})
        assert "config_conflict" in dw.world.result().degraded
    finally:
        dw.close()


def test_a_decision_that_raises_is_said_at_once_and_the_run_is_degraded(monkeypatch):
    """The agent publishes a failed command at once (the lock-step world does not wait out its
    deadline); the world flies the aircraft's fallback and marks the run degraded."""
    from agent.mpc_logic import MpcLogic
    from daa.runner import run_inprocess

    real = MpcLogic.decide

    def flaky(self, own, tracks):
        if 20.0 <= own.t < 25.0:
            raise ValueError("attempt to get argmin of an empty sequence")
        return real(self, own, tracks)

    monkeypatch.setattr(MpcLogic, "decide", flaky)
    res = run_inprocess(paper_encounter(90, 120, "partial", t_cpa=60.0, duration=40.0))
    failed = [e for e in res.events if e["kind"] == "decision_failed"]
    assert [e["t"] for e in failed] == [20.0, 21.0, 22.0, 23.0, 24.0] and all(e["ac_id"] == 2 for e in failed)
    assert "ValueError" in failed[0]["detail"] and "flying" in failed[0]["detail"]
    assert "decisions_failed" in res.degraded and not [e for e in res.events if e["kind"] == "command_missed"]
    # on a bus: the failed command is published at once, with its reason
    bus = InMemoryBus()
    cfg = World(paper_encounter(90, 120, "partial", duration=30.0), "r").agent_config(2)
    node = AgentNode(bus, "r", 2, cfg)
    got = []
    bus.subscribe(keys.cmd("r", 2), lambda k, p: got.append(codec.decode(p, msg.Command)))
    w = World(paper_encounter(90, 120, "partial", duration=30.0), "r")
    for _ in range(21):
        w.step({})
    node.decide(w.percept(2))
    assert got[-1].status.startswith(msg.DECISION_FAILED + "ValueError") and node.decisions_failed == 1


def test_a_refused_second_agents_intents_are_dropped(pair):
    router, client = pair
    run = "twin"
    node, cfg = _configured_agent(client, run, epoch=3, ac=1)
    try:
        time.sleep(0.3)
        router.publish(keys.config(run, 1), codec.encode(cfg))
        assert _until(lambda: node.core is not None)
        router.publish(keys.events(run), codec.encode(msg.Event(run, 1.0, "agent_refused", 2, "session=twin")))
        assert _until(lambda: node.refused.get(2) == {"twin"})
        wp = [msg.Waypoint(0.0, 0.0, 0.0)]
        for session in ("twin", "owner"):
            router.publish(keys.intent(run, 2), codec.encode(msg.Intent(run, 2, 1.0, 61.7, wp, 0, None, [], 3, session)))
        router.publish(keys.intent(run, 2), codec.encode(msg.Intent(run, 2, 1.0, 61.7, wp, 0, None, [], 4, "owner")))
        assert _until(lambda: len(node._pending) == 1)
        time.sleep(0.3)
        assert [it.session for it in node._pending] == ["owner"] and node._pending[0].epoch == 3
        st = node.stats.snapshot()
        assert st["Intent.session: a refused second agent"] == 1 and st["Intent.epoch: another run"] == 1
    finally:
        node.close()


def test_the_world_waits_for_a_logic_that_is_building(pair):
    """An agent that reports it is building is waited for beyond the join timeout (a first MPC build
    on a cold cache took 39 s; three on two cores about 2.5 min, past the 120 s timeout)."""
    router, client = pair
    run = "build"
    dw = DistributedWorld(router, paper_encounter(90, 120, duration=10.0), run)
    toks = [client.declare_token(keys.alive(run, i)) for i in (1, 2)]
    try:
        assert _until(lambda: dw.alive == {1, 2})
        assert not dw.wait_for_agents(0.3)  # nobody building, nobody ready: the timeout holds
        for i in (1, 2):
            client.publish(keys.agent_events(run, i), _event(run, i, "agent_building", "logic mpc"))
        assert _until(lambda: set(dw.building) == {1, 2})

        def ack_later():
            time.sleep(1.5)
            for i in (1, 2):
                client.publish(keys.agent_events(run, i), _event(run, i, "agent_joined", msg.ack_detail("mpc", f"s{i}")))

        threading.Thread(target=ack_later, daemon=True).start()
        t0 = time.monotonic()
        assert dw.wait_for_agents(0.3)  # past its 0.3 s: they were building
        assert 1.0 < time.monotonic() - t0 < 10.0 and not dw.building
    finally:
        for t in toks:
            t.undeclare()
        dw.close()


def test_the_stop_is_repeated_until_acknowledged(pair):
    router, client = pair
    run = "stop"
    dw = DistributedWorld(router, paper_encounter(90, 120, duration=10.0), run)
    stops = []
    sub = client.subscribe(keys.control(run), lambda k, p: stops.append(codec.decode(p, msg.RunControl)))
    tok = client.declare_token(keys.alive(run, 1))

    def ack_third():
        _until(lambda: len(stops) >= 3)
        client.publish(keys.agent_events(run, 1), _event(run, 1, "agent_stopped", "stop"))

    try:
        assert _until(lambda: 1 in dw.alive)
        th = threading.Thread(target=ack_third, daemon=True)
        th.start()
        t0 = time.monotonic()
        dw.close("stop")
        assert time.monotonic() - t0 < 4.0 and dw.stop_unacknowledged == []
        assert len(stops) >= 3 and {s.epoch for s in stops} == {dw.world.epoch} and dw.world.epoch > 0
    finally:
        sub.undeclare()
        tok.undeclare()


def test_a_lost_stop_does_not_keep_the_agents_waiting(tmp_path):
    """The finding: with --faults drop=0.2,delay=0.5,dup=0.1 on the world the final stop was lost,
    so the agents waited out their 60 s rejoin window and exited 1. The stop is now repeated until
    each agent acknowledges it: they exit 0 within seconds of the world."""
    procs = Procs(tmp_path)
    try:
        port, out = free_port(), tmp_path / "dist.json"
        w = procs.world(port, out, [*SHORT, "--equipage", "all", "--deadline", "2"], run="lossy",
                        extra=["--faults", "drop=0.2,delay=0.5,dup=0.1,seed=3"])
        agents = [procs.agent(i, port, run="lossy") for i in (1, 2)]
        assert procs.wait(w, 600) in (exit_codes.OK, exit_codes.DEGRADED), procs.logs()
        t_world = time.monotonic()
        for a in agents:
            assert procs.wait(a, 30) == exit_codes.OK, procs.logs()
        assert time.monotonic() - t_world < 15.0
        res = json.loads(out.read_text())
        assert res["distributed"]["status"] == "completed" and res["distributed"]["authenticated"] is False
        assert res["distributed"]["epoch"] > 0
    finally:
        procs.close()


def test_a_refused_twin_never_steers_its_neighbour(tmp_path):
    """The finding: two `daa-agent --id 2` with both aircraft equipped; the twin was refused and
    exited 1, but its intents reached aircraft 1 and the run was not the reference run (HMD apart in
    the 6th digit). The world now names the session it flies each aircraft with in its percepts:
    the twin never decides, and the run is the in-process run bit for bit."""
    from tests.dist_util import metrics_of

    procs = Procs(tmp_path)
    try:
        scenario = ["--track", "90", "--speed", "120", "--equipage", "all", "--t-cpa", "100", "--duration", "160"]
        port, out, ref = free_port(), tmp_path / "dist.json", tmp_path / "ref.json"
        r = procs.reference(ref, scenario)
        w = procs.world(port, out, scenario, run="twins")
        procs.agent(1, port, run="twins")
        twins = [procs.agent(2, port, run="twins", name=f"agent2{x}") for x in "ab"]
        assert procs.wait(w, 300) == exit_codes.OK, procs.logs()
        assert sorted(procs.wait(p, 30) for p in twins) == [exit_codes.OK, exit_codes.FAILED], procs.logs()
        assert procs.wait(r, 300) == 0
        res, inproc = json.loads(out.read_text()), json.loads(ref.read_text())
        assert res["distributed"]["trajectory_sha256"] == inproc["trajectory_sha256"]
        assert metrics_of(res) == metrics_of(inproc)
    finally:
        procs.close()


def test_a_join_claim_counts_only_while_its_claimant_is_there(pair):
    """The finding: without --secure, a client sending join requests under made-up sessions took
    both aircraft from real `--id auto` agents. A claim now needs the claimant's own live token, and
    a claimant that goes frees its unused claim."""
    router, client = pair
    run = "claims"
    dw = DistributedWorld(router, paper_encounter(90, 120, duration=10.0), run)
    answers = []
    subs = [client.subscribe(keys.assignment(run, s), lambda k, p: answers.append(codec.decode(p, msg.Assignment)))
            for s in ("madeup", "real")]
    try:
        time.sleep(0.3)
        client.publish(keys.join(run), codec.encode(msg.JoinRequest(run, "madeup")))
        assert _until(lambda: dw.stats.snapshot().get("JoinRequest.session: no live claimant token") == 1)
        time.sleep(0.3)
        assert answers == [] and dw.claims == {}
        tok = client.declare_token(keys.claimant(run, "real"))
        assert _until(lambda: "real" in dw.claimants)
        client.publish(keys.join(run), codec.encode(msg.JoinRequest(run, "real")))
        assert _until(lambda: len(answers) == 1) and answers[0].ac_id == 1 and dw.claims[1][0] == "real"
        tok.undeclare()  # it went before joining: aircraft 1 is free again
        assert _until(lambda: dw.claims == {} and "real" not in dw.claimants)
    finally:
        for s in subs:
            s.undeclare()
        dw.close()


def test_two_truths_for_one_sitl_aircraft_are_caught():
    """Without --secure any process may publish a SITL aircraft's state: two that disagree at one
    time are counted (the run's result says degraded, ``sitl_truth_conflict``)."""
    from types import SimpleNamespace

    from world.sitl.remote import RemoteSitl

    bus = InMemoryBus()
    spec = SimpleNamespace(id=2, x_m=0.0, y_m=0.0, z=2438.4, sigma=0.0, speed=61.7)
    sim = RemoteSitl(bus, "r", spec, SimpleNamespace(lat_deg=47.0, lon_deg=8.0, alt_m=0.0), "model")
    state = msg.SitlState("r", 2, 5.0, 100.0, 0.0, 2438.4, 0.0, 61.7, 5, 0, 5)
    for st in (state, state, dataclasses.replace(state, guidance_received=6)):  # the same truth again
        bus.publish(keys.sitl_state("r", 2), codec.encode(st))
    assert sim.truth_conflicts == 0
    bus.publish(keys.sitl_state("r", 2), codec.encode(dataclasses.replace(state, x=900.0)))
    assert sim.truth_conflicts == 1 and sim.report()["truth_conflicts"] == 1
    sim.close()


def test_a_world_killed_and_started_again_is_flown_afresh_end_to_end(tmp_path):
    """The finding, end to end: the world is killed mid-run and a new one started with the same
    options within the agents' 60 s rejoin window. The agents used to "rejoin" with the old run's
    state (every MPC decision failed, 10 s a tick, NMAC). Now they build new logics for the new
    epoch: the second run completes clean, and it is the in-process run bit for bit."""
    import signal

    from tests.dist_util import wait_for_line

    procs = Procs(tmp_path)
    try:
        scenario = ["--track", "90", "--speed", "120", "--equipage", "all", "--t-cpa", "100", "--duration", "160"]
        port, out, ref = free_port(), tmp_path / "dist.json", tmp_path / "ref.json"
        r = procs.reference(ref, scenario)
        first = procs.world(port, tmp_path / "first.json", scenario, run="again", extra=["--progress", "20"],
                            name="world1")
        agents = [procs.agent(i, port, run="again") for i in (1, 2)]
        wait_for_line(first.logfile, "daa-world: t=40 s", 300, first)
        first.send_signal(signal.SIGKILL)
        procs.wait(first, 30)
        second = procs.world(port, out, scenario, run="again", name="world2")
        assert procs.wait(second, 300) == exit_codes.OK, procs.logs()
        for a in agents:
            assert procs.wait(a, 60) == exit_codes.OK, procs.logs()
            assert "the world started again" in a.logfile.read_text()
        assert procs.wait(r, 300) == 0
        res, inproc = json.loads(out.read_text()), json.loads(ref.read_text())
        assert res["status"] == "ok" and not res["nmac"] and res["distributed"]["status"] == "completed"
        assert res["distributed"]["tick_wall_s"]["max"] < 5.0  # no tick waited out a 10 s deadline
        assert res["distributed"]["trajectory_sha256"] == inproc["trajectory_sha256"]
    finally:
        procs.close()
