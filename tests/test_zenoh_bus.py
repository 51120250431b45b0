"""ZenohBus: the Bus interface over Zenoh (a router and a client session in this process)."""
from __future__ import annotations

import threading
import time

import pytest

from bus_schemas import codec, keys
from bus_schemas import messages as msg
from bus_schemas.bus import Bus
from bus_schemas.zenoh_bus import ZenohBus, zenoh_config
from tests.dist_util import free_port, until as _until



def test_is_a_bus_and_keeps_order_across_keys(pair):
    router, client = pair
    assert isinstance(client, Bus)
    got, lock = [], threading.Lock()

    def rec(tag):
        def cb(key, payload):
            with lock:
                got.append((tag, key, payload))
        return cb

    client.subscribe("daa/t/ac/*/obs", rec("obs"))
    client.subscribe("daa/t/ac/1/state", rec("state"))
    sub = client.subscribe("daa/t/**", rec("all"))
    time.sleep(0.3)  # let the declarations reach the router
    n = 300
    for i in range(n):
        router.publish("daa/t/ac/1/obs", b"o%d" % i)
        router.publish("daa/t/ac/1/state", b"s%d" % i)
    assert _until(lambda: len(got) == 4 * n)
    per_key = [(t, p) for t, k, p in got if t != "all"]
    assert per_key == [x for i in range(n) for x in (("obs", b"o%d" % i), ("state", b"s%d" % i))]
    sub.undeclare()
    sub.undeclare()  # idempotent
    router.publish("daa/t/ac/2/obs", b"late")
    assert _until(lambda: any(p == b"late" for _, _, p in got))
    time.sleep(0.2)
    assert not any(t == "all" and p == b"late" for t, _, p in got)


def test_liveliness_tokens_appear_and_go(pair):
    router, client = pair
    seen = []
    router.subscribe_liveliness("daa/t/ac/*/alive", lambda k, alive: seen.append((k, alive)))
    tok = client.declare_token("daa/t/ac/7/alive")
    assert _until(lambda: ("daa/t/ac/7/alive", True) in seen)
    later = []  # history: a subscriber declared afterwards is told about the live token at once
    router.subscribe_liveliness("daa/t/ac/*/alive", lambda k, alive: later.append((k, alive)), history=True)
    assert _until(lambda: later == [("daa/t/ac/7/alive", True)])
    tok.undeclare()
    assert _until(lambda: ("daa/t/ac/7/alive", False) in seen)


def test_a_raising_callback_is_counted_and_delivery_goes_on(pair):
    router, client = pair
    ok = []

    def boom(key, payload):
        raise RuntimeError("boom")

    client.subscribe("daa/t/x", boom)
    client.subscribe("daa/t/x", lambda k, p: ok.append(p))
    time.sleep(0.3)
    router.publish("daa/t/x", b"1")
    router.publish("daa/t/x", b"2")
    assert _until(lambda: ok == [b"1", b"2"])
    assert client.callback_errors == 2


def test_bad_keys_payloads_and_config_are_refused(pair):
    router, _ = pair
    with pytest.raises(ValueError):
        router.publish("daa/*/x", b"")
    with pytest.raises(TypeError):
        router.publish("daa/t/x", "text")
    with pytest.raises(ValueError):
        router.subscribe("daa//x", lambda k, p: None)
    with pytest.raises(ValueError):
        zenoh_config("broker")
    with pytest.raises(ValueError):
        zenoh_config("client", connect=["localhost"])


def test_client_without_router_gives_up(tmp_path):
    with pytest.raises(ConnectionError):
        ZenohBus(mode="client", connect=[f"tcp/127.0.0.1:{free_port()}"], open_timeout_s=1.0)


def test_corrupt_messages_are_counted_by_world_and_agent_never_fatal(pair):
    from agent.session import DistributedAgentNode
    from world.grid import paper_encounter
    from world.session import DistributedWorld

    router, client = pair
    run = "corrupt"
    dw = DistributedWorld(router, paper_encounter(90, 120, duration=10.0), run)
    node = DistributedAgentNode(client, run, 1)
    try:
        time.sleep(0.3)
        garbage = [b"", b"\xc1", b"\x81\xa1v\x63", codec.encode(msg.Tick(run, 0.0, 0))]
        for g in garbage:
            client.publish(keys.cmd(run, 1), g)  # to the world
            client.publish(keys.agent_events(run, 1), g)
            router.publish(keys.config(run, 1), g)  # to the agent
            router.publish(keys.percept(run, 1), g)
            router.publish(keys.intent(run, 2), g)
            router.publish(keys.control(run), g)
        n = len(garbage)
        # the world's node decodes commands; intents it keeps as bytes until a fallback needs a plan
        assert _until(lambda: dw.node.stats.total_rejected == n and dw.stats.total_rejected == n)
        assert _until(lambda: node.stats.total_rejected == 4 * n)
        assert node.core is None and not node.stop.is_set()
        # still working: a real config arrives and is acknowledged to the world
        tok = client.declare_token(keys.alive(run, 1))
        assert _until(lambda: 1 in dw.ready, 30)
        assert node.core is not None and node.core.cfg.clock.clock == "lockstep"
        tok.undeclare()
        assert _until(lambda: 1 not in dw.alive)
        assert [e["kind"] for e in dw.world.events] == ["agent_joined", "agent_left"]
    finally:
        node.close()
        dw.close()


def test_a_flood_on_one_key_is_bounded_drops_its_oldest_and_spares_the_others():
    port = free_port()
    router = ZenohBus(mode="router", listen=[f"tcp/127.0.0.1:{port}"])
    client = ZenohBus(mode="client", connect=[f"tcp/127.0.0.1:{port}"], open_timeout_s=10, max_backlog=50)
    gate, got, lock = threading.Event(), [], threading.Lock()

    def slow(key, payload):  # a receiver that cannot keep up: blocked until the flood is over
        gate.wait(30)
        with lock:
            got.append(payload)

    def other(key, payload):
        with lock:
            got.append(payload)

    try:
        client.subscribe("daa/t/flood", slow)
        client.subscribe("daa/t/other", other)
        client.subscribe("daa/t/big", other)
        time.sleep(0.3)
        n = 2000
        router.publish("daa/t/flood", b"first")  # taken by the dispatcher: it blocks in the callback
        time.sleep(0.2)
        for i in range(n):
            router.publish("daa/t/flood", b"f%d" % i)
        router.publish("daa/t/big", b"x" * (codec.MAX_PAYLOAD_BYTES + 1))
        for i in range(10):
            router.publish("daa/t/other", b"o%d" % i)
        assert _until(lambda: client.dropped.get("daa/t/flood", 0) == n - 50)
        assert _until(lambda: client.dropped.get("oversized", 0) == 1)
        def pending():
            with client._qcv:
                return client._pending

        assert _until(lambda: pending() == 50 + 10)  # the flood's newest 50 and all of the other key
        time.sleep(0.2)
        assert pending() == 50 + 10  # and no more
        gate.set()
        assert _until(lambda: len(got) == 1 + 50 + 10)
        with lock:
            flood = [p for p in got if p.startswith(b"f") or p == b"first"]
            others = [p for p in got if p.startswith(b"o")]
        assert flood == [b"first"] + [b"f%d" % i for i in range(n - 50, n)]  # newest kept, in order
        assert others == [b"o%d" % i for i in range(10)]
    finally:
        gate.set()
        client.close()
        router.close()


def test_agent_queue_is_bounded_and_garbage_never_counts_as_a_percept(pair):
    from agent.session import MAX_QUEUED, DistributedAgentNode

    router, client = pair
    run = "qbound"
    node = DistributedAgentNode(client, run, 1)
    gate, started = threading.Event(), threading.Event()

    def blocked(key, p):  # the decision thread, stuck in a long solve
        started.set()
        gate.wait(30)

    node._decide_queued = blocked
    try:
        def percept(t):
            st = msg.AircraftState(run, 1, t, 0.0, 0.0, 0.0, 0.0, 60.0, 0.0)
            return codec.encode(msg.Percept(run, 1, t, st, []))

        node._enqueue_percept(percept(0.0))
        assert started.wait(10)
        seq = node._state_seq
        node._enqueue_percept(b"\xc1garbage")
        node._enqueue_percept(codec.encode(msg.Percept(run, 2, 1.0, msg.AircraftState(run, 2, 1.0, 0, 0, 0, 0, 60, 0), [])))
        assert node._state_seq == seq  # neither queued: garbage cannot displace a genuine percept
        assert node.stats.total_rejected == 2
        for k in range(1, 31):
            node._enqueue_percept(percept(float(k)))
        with node._cv:
            kept = [item[2].t for item in node._queue if item[3]]
        assert kept == [float(k) for k in range(31 - MAX_QUEUED, 31)]  # the newest, in order
        assert node.dropped_queued == 30 - MAX_QUEUED
    finally:
        gate.set()
        node.close()


def test_a_connection_error_names_the_endpoint_without_rust_source_paths():
    from bus_schemas.zenoh_bus import _without_source

    raw = ("Unable to connect to any of [Single(tcp/127.0.0.1:1)]. Timeout! at "
           "/root/.cargo/git/checkouts/zenoh-9c599d5ef3e0480e/cc83980/zenoh/src/net/runtime/orchestrator.rs:388.")
    assert _without_source(Exception(raw)) == "Unable to connect to any of [Single(tcp/127.0.0.1:1)]. Timeout!"
    assert _without_source(Exception("plain message")) == "plain message"


def test_inline_subscriptions_run_on_zenohs_thread_in_order_and_survive_a_raising_callback(pair):
    router, client = pair
    got, threads, lock = [], set(), threading.Lock()

    def cb(tag):
        def f(key, payload):
            with lock:
                threads.add(threading.current_thread().name)
                got.append((tag, payload))
            if payload == b"boom":
                raise RuntimeError("a bad callback")
        return f

    a = client.subscribe("daa/t/ac/*/cmd", cb("cmd"), inline=True)
    client.subscribe("daa/t/ac/*/intent", cb("intent"), inline=True)
    queued = []
    client.subscribe("daa/t/ac/1/cmd", lambda k, p: queued.append(threading.current_thread().name))
    time.sleep(0.3)
    n = 200
    for i in range(n):
        router.publish("daa/t/ac/1/intent", b"i%d" % i)
        router.publish("daa/t/ac/1/cmd", b"c%d" % i)
    router.publish("daa/t/ac/1/cmd", b"boom")
    router.publish("daa/t/ac/1/cmd", b"after")
    assert _until(lambda: len(got) == 2 * n + 2 and len(queued) == n + 2)
    # one link, inline on both keys: publication order across the keys, as the dispatcher keeps it
    assert got[:2 * n] == [x for i in range(n) for x in (("intent", b"i%d" % i), ("cmd", b"c%d" % i))]
    assert got[-1] == ("cmd", b"after") and client.callback_errors == 1
    assert "zenoh-bus-dispatch" not in threads and set(queued) == {"zenoh-bus-dispatch"}
    a.undeclare()
    router.publish("daa/t/ac/1/cmd", b"late")
    assert _until(lambda: len(queued) == n + 3)
    time.sleep(0.2)
    assert ("cmd", b"late") not in got


def test_a_pulled_subscription_keeps_the_newest_in_order_and_counts_a_full_ring(pair):
    router, client = pair
    sub = client.subscribe_pull("daa/pull/ac/*/intent", capacity=5)
    time.sleep(0.3)  # the subscription reaches the router
    for i in range(8):
        router.publish(f"daa/pull/ac/{i}/intent", b"i%d" % i)
    time.sleep(0.5)  # all 8 in the ring of 5 before it is looked at
    got = sub.drain()
    assert got == [(f"daa/pull/ac/{i}/intent", b"i%d" % i) for i in range(3, 8)]  # the oldest 3 went
    assert client.dropped == {"daa/pull/ac/*/intent (pulled, ring full)": 1}
    router.publish("daa/pull/ac/9/intent", b"i9")
    assert _until(lambda: got.extend(sub.drain()) or len(got) == 6)
    assert "daa/pull/ac/*/intent (pulled, ring full)" in client.dropped and client.dropped[
        "daa/pull/ac/*/intent (pulled, ring full)"] == 1  # one sample is no full ring
    sub.undeclare()
    router.publish("daa/pull/ac/1/intent", b"late")
    time.sleep(0.2)
    assert sub.drain() == []
    with pytest.raises(ValueError, match="capacity"):
        client.subscribe_pull("daa/pull/x", capacity=0)


def test_no_shared_memory_whatever_the_mode():
    # Zenoh's default routes payloads above 3 kB through shared memory on one host: with 52 agents'
    # 5 kB intents that was most of the CPU of a tick (bus_schemas.zenoh_bus, module docstring)
    for mode in ("router", "peer", "client"):
        cfg = zenoh_config(mode, listen=["tcp/127.0.0.1:0"] if mode == "router" else ())
        assert cfg.get_json("transport/shared_memory/enabled") == "false"
