"""bus_schemas: message round-trips, every class of decode rejection, keys, the in-memory bus, units."""
from __future__ import annotations

import ast
import dataclasses
import logging
import math
import pathlib
import struct

import msgpack
import numpy as np
import pytest

from bus_schemas import codec, keys, messages, units
from bus_schemas.bus import Bus, InMemoryBus, Subscription, key_expr_matches, validate_key_expr
from bus_schemas.codec import (
    MAX_PAYLOAD_BYTES,
    DecodeError,
    DecodeStats,
    EncodeError,
    decode,
    encode,
    safe_decode,
)
from bus_schemas.messages import (
    SCHEMA_VERSION,
    AgentConfig,
    ClockSettings,
    GeoOrigin,
    PassingSide,
    AircraftState,
    Assignment,
    Command,
    SitlConfig,
    SitlState,
    SitlStep,
    Event,
    Intent,
    JoinRequest,
    Observation,
    Percept,
    Plan,
    RunControl,
    Tick,
    Waypoint,
)

@pytest.fixture(autouse=True)
def _full_decode(monkeypatch, request):
    """These tests are of the decoder: every decode here unpacks and builds the message, as a
    receiver in another process does (``codec._Encoded`` hands the sender's own message back to
    a decode of the very bytes it just encoded; the ``shared_`` tests check that)."""
    if "shared_" not in request.node.name:
        monkeypatch.setattr(codec, "_ENCODED", codec._Encoded(size=0))


# Floats chosen to catch any lossy path: negative zero, subnormal, non-terminating binary
# fractions, values near the bounds.
ODD = [-0.0, 5e-324, 0.1, 1.0 / 3.0, math.pi, -2.718281828459045, 123456.78901234567]


def examples() -> list:
    wp = [Waypoint(0.1, -1.0 / 3.0, math.pi), Waypoint(5e-324, -0.0, -math.pi / 2)]
    plan = Plan(t0=12.5, dt=0.1, xy=[(float(i) * 0.1, -float(i) / 3.0) for i in range(1000)])
    return [
        Waypoint(1.0 / 3.0, -0.0, 2.0 * math.pi),
        plan,
        AircraftState("run-1", 0, 0.0, 0.1, -1.0 / 3.0, 1524.0, math.pi, 400.0, -1.0),
        Observation("run_2", 65535, 7, 1e6, 9999999.0, -9999999.0, -0.0, 257.2222, -5e-324),
        Intent("r", 3, 1.5, 51.44444444444444, wp, 2, plan, [0.1, -1.0, 1.0]),
        Intent("r", 3, 1.5, 51.4, [], 0, None, []),
        Command("r", 12, 3.3000000000000003, 0.9999999999999999, 0.0123, "Solve_Succeeded"),
        Tick("R-9_x", 0.0, 0),
        Tick("R", 1e9, 2**63 - 1),
        AgentConfig(
            "r", 1, 100.0, 3048.0, wp[0], wp, True, "mpc", "predict", 2.0, 0.05235987755982988,
            {"horizon": 20, "variant": "paper", "solver": "ipopt", "disk": False, "r": 0.0},
            ClockSettings("lockstep", 5.0), GeoOrigin(47.0, 8.0, 0.0),
        ),
        AgentConfig("r", 2, 1e-9, -1000.0, wp[1], [], False, "acasxu", "common", 0.0, 1.0, {}),
        AgentConfig("r", 2, 1.0, 0.0, wp[1], [], True, "ext", "delay", 0.0, 1.0, {"q_track": 0.1, "w": -0.0}),
        ClockSettings("realtime", 0.5),
        GeoOrigin(-89.0, 180.0, 20000.0),
        RunControl("r", "start", 600.0, 0.1, 2**64 - 1),
        RunControl("r", "abort", 0.0, 1e-3, 0),
        Event("r", 4.2, "command_missed", 3, "no command for tick 42"),
        Event("r", 0.0, "agent_joined", None, ""),
        Percept("r", 4, 2.0, AircraftState("r", 4, 2.0, 1.0, 2.0, 3.0, 0.5, 60.0, 0.01),
                [Observation("r", 4, j, 2.0, 1.0 / 3.0, -0.0, 10.0, 5e-324, -60.0) for j in (1, 2, 65535)]),
        Percept("r", 1, 0.0, AircraftState("r", 1, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0), []),
        JoinRequest("compose", "0f3a9c2e11d4b7a8"),
        Assignment("compose", "0f3a9c2e11d4b7a8", 3, ""),
        Assignment("compose", "x", None, "every aircraft of the run already has an agent (2 to hand out)"),
        SitlConfig("r", 2, 18520.0, -0.0, 2438.4, math.pi / 2, 61.73333333333333, 47.0, 8.0, 400.0, 1.0, "DHC6"),
        SitlStep("r", 2, 599.0, 1.0, 600),
        SitlState("r", 2, 600.0, 0.1, -1.0 / 3.0, 2438.4, -math.pi, 61.7, 600, 0, 1203),
        Intent("r", 3, 1.5, 51.4, [], 0, None, [], sides=[PassingSide(4, -1, 0.6, -0.8, 1.5),
                                                         PassingSide(0, 1, -1.0, 0.0, 0.0)]),
        PassingSide(65535, 1, 1.0 / math.sqrt(2.0), -1.0 / math.sqrt(2.0), 1e9),
    ]


def float_bits(obj) -> list:
    """Every float in a message, as its exact bit pattern (walks dataclasses, lists, tuples, dicts)."""
    out = []
    if dataclasses.is_dataclass(obj):
        for f in dataclasses.fields(obj):
            out += [f.name] + float_bits(getattr(obj, f.name))
    elif isinstance(obj, (list, tuple)):
        for v in obj:
            out += float_bits(v)
    elif isinstance(obj, np.ndarray):  # packed points (wire format 4)
        for v in obj.tolist():
            out += float_bits(v)
    elif isinstance(obj, dict):
        for k, v in obj.items():
            out += [k] + float_bits(v)
    elif isinstance(obj, float):
        out.append(struct.pack("<d", obj))
    else:
        out.append((type(obj).__name__, obj))
    return out


# --- round trips -----------------------------------------------------------------------------------
@pytest.mark.parametrize("msg", examples(), ids=lambda m: type(m).__name__)
def test_round_trip_bit_exact(msg):
    data = encode(msg)
    back = decode(data)
    assert type(back) is type(msg)
    assert back == msg
    assert float_bits(back) == float_bits(msg)  # bit-exact, incl. -0.0 and subnormals
    assert decode(data, type(msg)) == msg
    assert encode(back) == data  # canonical: re-encoding gives the same bytes


def test_every_message_type_has_an_example():
    assert {type(m) for m in examples()} == set(messages.MESSAGE_TYPES)


def test_wire_layout_is_a_map_with_version_and_type():
    cmd = Command("r", 1, 2.0, 0.1, 0.01, "ok")
    wire = msgpack.unpackb(encode(cmd))
    assert wire == {"v": SCHEMA_VERSION, "type": "Command", "run": "r", "ac_id": 1, "t": 2.0,
                    "turn_rate": 0.1, "solve_time_s": 0.01, "status": "ok", "session": ""}
    intent = msgpack.unpackb(encode(Intent("r", 1, 0.0, 50.0, [Waypoint(1.0, 2.0, 0.0)], 0,
                                           Plan(0.0, 1.0, [(1.0, 2.0)]), [])))
    assert intent["route"] == [{"x": 1.0, "y": 2.0, "sigma": 0.0}]
    # wire format 4: a plan's points are one bin of little-endian float64, x0 y0 x1 y1 ...
    assert intent["plan"] == {"t0": 0.0, "dt": 1.0, "xy": struct.pack("<2d", 1.0, 2.0)}


def test_decoded_types_are_plain_python():
    back = decode(encode(examples()[4]))
    assert isinstance(back.route, list) and all(type(w) is Waypoint for w in back.route)
    xy = back.plan.xy  # packed points come back as a read-only float64 array
    assert type(xy) is np.ndarray and xy.shape == (1000, 2) and xy.dtype == np.float64
    assert not xy.flags.writeable
    assert xy[999].tolist() == [99.9, -333.0] and xy.tolist() == [list(p) for p in examples()[1].xy]
    cfg = decode(encode(examples()[9]))
    assert [type(v) for v in cfg.settings.values()] == [int, str, str, bool, float]
    assert type(cfg.clock) is ClockSettings and type(cfg.origin) is GeoOrigin


def test_ints_accepted_for_floats_and_converted():
    data = msgpack.packb({"v": SCHEMA_VERSION, "type": "Tick", "run": "r", "t": 3, "seq": 1})
    tick = decode(data)
    assert tick.t == 3.0 and type(tick.t) is float
    cmd = Command("r", 1, 2, 0, 0, "ok")  # ints in float fields, as a sender might write them
    back = decode(encode(cmd))
    assert type(back.t) is float and type(back.turn_rate) is float and back.t == 2.0


def test_numpy_values_are_converted_on_encode():
    xy = np.arange(20, dtype=float).reshape(10, 2)
    intent = Intent("r", np.int64(4), np.float64(1.25), np.float32(50.0),
                    [Waypoint(np.float64(1.0), np.float32(2.5), np.float64(0.5))], np.int32(1),
                    Plan(np.float64(0.0), np.float64(0.5), xy), np.array([0.1, -0.2]))
    back = decode(encode(intent))
    assert back.ac_id == 4 and type(back.ac_id) is int
    assert np.array_equal(back.plan.xy, xy) and back.plan == Plan(0.0, 0.5, [tuple(r) for r in xy.tolist()])
    assert back.queued_turn_rates == [0.1, -0.2]
    assert type(back.queued_turn_rates[0]) is float
    cfg = AgentConfig("r", 1, 50.0, 0.0, Waypoint(0, 0, 0), [], np.bool_(True), "m", "common", 1.0, 0.1,
                      {"a": np.float64(1.5), "b": np.int64(3), "c": np.bool_(False)})
    back = decode(encode(cfg))
    assert back.equipped is True and back.settings == {"a": 1.5, "b": 3, "c": False}
    assert [type(v) for v in back.settings.values()] == [float, int, bool]


def test_optional_fields_accept_nil():
    assert decode(encode(Event("r", 0.0, "info", None, "x"))).ac_id is None
    assert decode(encode(Intent("r", 1, 0.0, 1.0, [], 0, None, []))).plan is None


# --- a payload decoded in the process that encoded it ----------------------------------------------
def typed(obj):
    """A message as nested (type, value) pairs: equal only if every value has the same type too
    (a numpy float64 equals a float in value, not here); arrays by dtype, shape, flags, values."""
    if dataclasses.is_dataclass(obj):
        return (type(obj).__name__, [typed(getattr(obj, f.name)) for f in dataclasses.fields(obj)])
    if isinstance(obj, (list, tuple)):
        return (type(obj).__name__, [typed(v) for v in obj])
    if isinstance(obj, dict):
        return ("dict", [(k, typed(v)) for k, v in obj.items()])
    if isinstance(obj, np.ndarray):
        return ("ndarray", str(obj.dtype), obj.shape, obj.flags.writeable, obj.flags.c_contiguous,
                float_bits(obj.tolist()))
    return (type(obj).__name__, float_bits(obj) if isinstance(obj, float) else obj)


def decoded_form(msg):
    """``msg`` with its plan's points as decode gives them (a read-only float64 array)."""
    if type(msg) is Plan:
        xy = np.array(msg.xy, dtype=float).reshape(-1, 2)
        xy.flags.writeable = False
        return Plan(msg.t0, msg.dt, xy)
    if type(msg) is Intent and msg.plan is not None:
        return dataclasses.replace(msg, plan=decoded_form(msg.plan))
    return msg


@pytest.mark.parametrize("msg", [decoded_form(m) for m in examples()], ids=lambda m: type(m).__name__)
def test_shared_a_payload_decoded_where_it_was_encoded_is_the_message_itself(msg):
    data = encode(msg)
    elsewhere = decode(bytes(bytearray(data)))  # the same bytes, another object: decoded in full
    assert elsewhere is not msg and elsewhere == msg
    if type(msg) is AgentConfig:  # its settings map is left to the tree: never shared
        assert decode(data) is not msg
        return
    assert decode(data) is msg and decode(data, type(msg)) is msg
    assert typed(msg) == typed(elsewhere)  # ... which is exactly what a receiver elsewhere gets
    other = Tick if type(msg) is not Tick else Command
    with pytest.raises(DecodeError, match=f"type: expected {other.__name__}"):
        decode(data, other)  # the expected type is still checked


def test_shared_only_messages_already_in_decoded_form():
    cmd = Command("r", 1, np.float64(2.0), 0.1, 0.0, "ok")  # a numpy float: a float on the wire
    back = decode(encode(cmd))
    assert back is not cmd and type(back.t) is float
    xy = np.arange(8, dtype=float).reshape(4, 2)  # writeable, where a decoded plan's is read-only
    for plan in (Plan(0.0, 1.0, xy), Plan(0.0, 1.0, xy.tolist()), Plan(0.0, 1.0, np.asfortranarray(xy))):
        intent = Intent("r", 1, 0.0, 50.0, [], 0, plan, [])
        back = decode(encode(intent))
        assert back is not intent and not back.plan.xy.flags.writeable and back == intent
    xy.flags.writeable = False
    intent = Intent("r", 1, 0.0, 50.0, [], 0, Plan(0.0, 1.0, xy), [])
    assert decode(encode(intent)) is intent
    bad = encode(Command("r", 1, 2.0, 0.1, 0.0, "ok"), validate=False)  # what a test may put on the wire
    assert decode(bad) is not None


def test_shared_messages_are_forgotten_after_the_last_few_hundred():
    first = Command("r", 1, 0.0, 0.0, 0.0, "ok")
    data = encode(first)
    for i in range(300):
        encode(Command("r", 1, float(i), 0.0, 0.0, "ok"))
    back = decode(data)
    assert back == first and back is not first  # decoded in full: the registry stays small


# --- rejections ---------------------------------------------------------------------------------
def wire_of(msg) -> dict:
    return msgpack.unpackb(encode(msg))


def pack(obj) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


CMD = Command("r", 1, 2.0, 0.1, 0.01, "ok")
INTENT = Intent("r", 1, 0.0, 50.0, [Waypoint(0.0, 0.0, 0.0)] * 3, 1, Plan(0.0, 1.0, [(0.0, 0.0)] * 10), [0.0] * 3)
PERCEPT = Percept("r", 1, 5.0, AircraftState("r", 1, 5.0, 0.0, 0.0, 0.0, 0.0, 50.0, 0.0),
                  [Observation("r", 1, j, 5.0, 0.0, 0.0, 0.0, 0.0, 0.0) for j in (2, 3)])
CFG = AgentConfig("r", 1, 50.0, 100.0, Waypoint(0.0, 0.0, 0.0), [], True, "ext", "predict", 1.0, 0.5, {"k": 1.0})


def mutated(msg, **changes) -> bytes:
    """The valid encoding of msg with top-level wire fields replaced (value DELETE removes one)."""
    w = wire_of(msg)
    for k, v in changes.items():
        if v is DELETE:
            del w[k]
        else:
            w[k] = v
    return pack(w)


DELETE = object()


def packed_xy(points) -> bytes:
    """Points as wire format 4 puts them: one bin of little-endian float64."""
    return b"".join(struct.pack("<2d", x, y) for x, y in points)


def nested(msg, path, value) -> bytes:
    """The valid encoding of msg with one nested wire value replaced; path is a list of keys/indices."""
    w = wire_of(msg)
    node = w
    for p in path[:-1]:
        node = node[p]
    node[path[-1]] = value
    return pack(w)


NAN, INF = float("nan"), float("inf")

REJECTIONS = [
    # payload level
    ("not bytes", "not bytes", "payload: expected bytes"),
    ("empty", b"", "payload: empty"),
    ("reserved byte", b"\xc1", "payload: malformed msgpack"),
    ("truncated", encode(CMD)[:-1], "payload: malformed msgpack"),
    ("bad utf-8", b"\x81\xa1v\xa2\xff\xfe", "payload: malformed msgpack"),
    ("trailing bytes", encode(CMD) + b"\x00", "payload: trailing bytes"),
    ("duplicate key", b"\x82\xa1v\x01\xa1v\x01", "payload: duplicate map key"),
    ("top-level list", pack([1, "Command"]), "payload: not a map"),
    ("top-level int", pack(7), "payload: not a map"),
    ("top-level nil", pack(None), "payload: not a map"),
    # header
    ("no version", mutated(CMD, v=DELETE), "v: missing"),
    ("version bool", mutated(CMD, v=True), "v: expected int"),
    ("version str", mutated(CMD, v="1"), "v: expected int"),
    ("next version", mutated(CMD, v=SCHEMA_VERSION + 1), "v: unsupported version"),
    ("version 1 (before Percept)", mutated(CMD, v=1), "v: unsupported version"),
    ("version 0", mutated(CMD, v=0), "v: unsupported version"),
    ("no type", mutated(CMD, type=DELETE), "type: missing"),
    ("type int", mutated(CMD, type=3), "type: expected str"),
    ("unknown type", mutated(CMD, type="Teleport"), "type: unknown message type"),
    ("type case", mutated(CMD, type="command"), "type: unknown message type"),
    # fields present / absent
    ("missing field", mutated(CMD, turn_rate=DELETE), "Command.turn_rate: missing"),
    ("extra field", mutated(CMD, colour="red"), "Command: unexpected field"),
    ("bytes key", pack({**wire_of(CMD), b"raw": 1}), "Command: non-string key"),
    ("nested missing", nested(INTENT, ["route", 1], {"x": 0.0, "y": 0.0}), "Intent.route[1].sigma: missing"),
    ("nested extra", nested(INTENT, ["plan", "extra"], 1), "Intent.plan: unexpected field"),
    # types
    ("bool for int", mutated(CMD, ac_id=True), "Command.ac_id: expected int"),
    ("float for int", mutated(CMD, ac_id=1.0), "Command.ac_id: expected int"),
    ("bool for float", mutated(CMD, turn_rate=False), "Command.turn_rate: expected float"),
    ("str for float", mutated(CMD, t="2.0"), "Command.t: expected float"),
    ("nil for float", mutated(CMD, t=None), "Command.t: expected float"),
    ("bytes for str", mutated(CMD, status=b"ok"), "Command.status: expected str"),
    ("int for str", mutated(CMD, run=5), "Command.run: expected str"),
    ("map for list", mutated(INTENT, route={}), "Intent.route: expected list"),
    ("list for map", mutated(INTENT, plan=[0.0, 1.0, []]), "Intent.plan: expected map"),
    ("str for bool", mutated(CFG, equipped="yes"), "AgentConfig.equipped: expected bool"),
    ("int for bool", mutated(CFG, equipped=1), "AgentConfig.equipped: expected bool"),
    ("nil for struct", mutated(CFG, initial=None), "AgentConfig.initial: expected map"),
    ("points not whole", nested(INTENT, ["plan", "xy"], bytes(24)), "Intent.plan.xy: not whole points"),
    ("points as lists (wire format 3)", nested(INTENT, ["plan", "xy"], [[0.0, 0.0]] * 10),
     "Intent.plan.xy: expected packed float64"),
    ("points as str", nested(INTENT, ["plan", "xy"], "\0" * 32), "Intent.plan.xy: expected packed float64"),
    ("setting list", nested(CFG, ["settings", "k"], [1]), "AgentConfig.settings['k']: expected float | int | str | bool"),
    ("ext type", mutated(CMD, t=msgpack.ExtType(5, b"x")), "Command.t: expected float"),
    # non-finite floats, everywhere
    ("nan", mutated(CMD, turn_rate=NAN), "Command.turn_rate: not finite"),
    ("inf", mutated(CMD, t=INF), "Command.t: not finite"),
    ("-inf", mutated(CMD, solve_time_s=-INF), "Command.solve_time_s: not finite"),
    ("nan waypoint", nested(INTENT, ["route", 2, "sigma"], NAN), "Intent.route[2].sigma: not finite"),
    ("inf plan", nested(INTENT, ["plan", "xy"], packed_xy([(0.0, 0.0)] * 7 + [(0.0, INF)] + [(0.0, 0.0)] * 2)),
     "Intent.plan.xy[7][1]: not finite"),
    ("nan plan", nested(INTENT, ["plan", "xy"], packed_xy([(NAN, 0.0)] * 3)), "Intent.plan.xy[0][0]: not finite"),
    ("nan queued", nested(INTENT, ["queued_turn_rates", 0], NAN), "Intent.queued_turn_rates[0]: not finite"),
    ("nan setting", nested(CFG, ["settings", "k"], NAN), "AgentConfig.settings['k']: not finite"),
    ("nan initial", nested(CFG, ["initial", "x"], NAN), "AgentConfig.initial.x: not finite"),
    # ranges
    ("ac_id -1", mutated(CMD, ac_id=-1), "Command.ac_id: out of range"),
    ("ac_id 65536", mutated(CMD, ac_id=65536), "Command.ac_id: out of range"),
    ("observer", mutated(Observation("r", 1, 2, 0, 0, 0, 0, 0, 0), observer=70000), "Observation.observer: out of range"),
    ("t < 0", mutated(CMD, t=-1e-9), "Command.t: out of range"),
    ("speed 0", mutated(INTENT, speed=0.0), "Intent.speed: out of range"),
    ("speed > 400", mutated(INTENT, speed=400.0001), "Intent.speed: out of range"),
    ("speed < 0", mutated(CFG, speed=-50.0), "AgentConfig.speed: out of range"),
    ("turn_rate > 1", mutated(CMD, turn_rate=1.0000001), "Command.turn_rate: out of range"),
    ("turn_rate < -1", mutated(CMD, turn_rate=-1.5), "Command.turn_rate: out of range"),
    ("queued > 1", nested(INTENT, ["queued_turn_rates", 2], 2.0), "Intent.queued_turn_rates[2]: out of range"),
    ("max_turn_rate 0", mutated(CFG, max_turn_rate=0.0), "AgentConfig.max_turn_rate: out of range"),
    ("plan dt 0", nested(INTENT, ["plan", "dt"], 0.0), "Intent.plan.dt: out of range"),
    ("plan x beyond 1e7 m", nested(INTENT, ["plan", "xy"], packed_xy([(0.0, 0.0)] * 3 + [(1.0000001e7, 0.0)])),
     "Intent.plan.xy[3][0]: out of range"),
    ("plan y below -1e7 m", nested(INTENT, ["plan", "xy"], packed_xy([(0.0, -1e300)])), "Intent.plan.xy[0][1]: out of range"),
    ("run dt < 0", mutated(RunControl("r", "start", 10.0, 0.1, 1), dt=-0.1), "RunControl.dt: out of range"),
    ("huge x", mutated(AircraftState("r", 1, 0, 0, 0, 0, 0, 1, 0), x=1e300), "AircraftState.x: out of range"),
    ("huge int", mutated(Tick("r", 0.0, 0), t=2**64 - 1), None),  # finite, t has no upper bound: accepted
    ("seed < 0", mutated(RunControl("r", "start", 10.0, 0.1, 1), seed=-1), "RunControl.seed: out of range"),
    ("seq < 0", mutated(Tick("r", 0.0, 0), seq=-5), "Tick.seq: out of range"),
    ("next_wp beyond route", mutated(INTENT, next_wp=4), "Intent.next_wp: beyond end of route"),
    ("percept: another's state", nested(PERCEPT, ["state", "ac_id"], 2), "Percept.state: not this aircraft's or not at t"),
    ("percept: stale state", nested(PERCEPT, ["state", "t"], 4.0), "Percept.state: not this aircraft's or not at t"),
    ("percept: another's observation", nested(PERCEPT, ["observations", 1, "observer"], 4),
     "Percept.observations: not this aircraft's or not at t"),
    ("percept: stale observation", nested(PERCEPT, ["observations", 0, "t"], 4.0),
     "Percept.observations: not this aircraft's or not at t"),
    ("percept: a target twice", nested(PERCEPT, ["observations", 1, "target"], 2), "Percept.observations: a target twice"),
    ("percept: self-observation", nested(PERCEPT, ["observations", 0, "target"], 1),
     "Percept.observations[0].target: equals observer"),
    ("self-observation", mutated(Observation("r", 1, 2, 0, 0, 0, 0, 0, 0), target=1), "Observation.target: equals observer"),
    # lengths
    ("plan 1001", nested(INTENT, ["plan", "xy"], bytes(16 * 1001)), "Intent.plan.xy: too long"),
    ("plan empty", nested(INTENT, ["plan", "xy"], b""), "Intent.plan.xy: too short"),
    ("route 101", mutated(INTENT, route=[{"x": 0.0, "y": 0.0, "sigma": 0.0}] * 101), "Intent.route: too long"),
    ("queued 101", mutated(INTENT, queued_turn_rates=[0.0] * 101), "Intent.queued_turn_rates: too long"),
    ("settings 65", mutated(CFG, settings={f"k{i}": i for i in range(65)}), "AgentConfig.settings: too long"),
    ("mpc horizon 5", mutated(CFG, logic="mpc", settings={"horizon": 5}), "AgentConfig.settings: not valid for its logic (bus_schemas.logic_settings)"),
    ("mpc unknown setting", mutated(CFG, logic="mpc", settings={"k": 1.0}), "AgentConfig.settings: not valid for its logic (bus_schemas.logic_settings)"),
    ("policy", mutated(CFG, policy="p"), "AgentConfig.policy: not an allowed value"),
    ("clock", mutated(CFG, clock={"clock": "fast", "intent_wait_s": 1.0}), "AgentConfig.clock.clock: not an allowed value"),
    ("status 257", mutated(CMD, status="x" * 257), "Command.status: too long"),
    ("detail 257", mutated(Event("r", 0.0, "info", None, ""), detail="é" * 257), "Event.detail: too long"),
    ("setting str 257", nested(CFG, ["settings", "k"], "x" * 257), "AgentConfig.settings['k']: too long"),
    ("empty logic", mutated(CFG, logic=""), "AgentConfig.logic: bad format"),
    # formats and allowed values
    ("run empty", mutated(CMD, run=""), "Command.run: bad format"),
    ("run slash", mutated(CMD, run="a/b"), "Command.run: bad format"),
    ("run wildcard", mutated(CMD, run="*"), "Command.run: bad format"),
    ("run newline", mutated(CMD, run="abc\n"), "Command.run: bad format"),
    ("run unicode", mutated(CMD, run="rün"), "Command.run: bad format"),
    ("run 65", mutated(CMD, run="a" * 65), "Command.run: bad format"),
    ("setting key", nested(CFG, ["settings"], {"bad key": 1}), "AgentConfig.settings.key: bad format"),
    ("control kind", mutated(RunControl("r", "start", 10.0, 0.1, 1), kind="pause"), "RunControl.kind: not an allowed value"),
    ("event kind", mutated(Event("r", 0.0, "info", None, ""), kind="INFO"), "Event.kind: not an allowed value"),
]


@pytest.mark.parametrize("data,reason", [(d, r) for _, d, r in REJECTIONS], ids=[n for n, _, _ in REJECTIONS])
def test_rejections(data, reason):
    if reason is None:
        decode(data)  # accepted
        return
    with pytest.raises(DecodeError) as info:
        decode(data)
    assert info.value.reason == reason
    assert isinstance(info.value, ValueError)
    assert str(info.value).startswith(reason)


def test_expected_type_mismatch():
    with pytest.raises(DecodeError) as info:
        decode(encode(Tick("r", 0.0, 1)), Command)
    assert info.value.reason == "type: expected Command"
    assert "Tick" in info.value.detail


def test_expected_must_be_a_message_class():
    with pytest.raises(TypeError):
        decode(encode(CMD), dict)


def test_size_limit_checked_before_unpacking(monkeypatch):
    def boom(*a, **k):
        raise AssertionError("unpackb called on an oversized payload")

    monkeypatch.setattr(codec.msgpack, "unpackb", boom)
    with pytest.raises(DecodeError) as info:
        decode(b"\x00" * (MAX_PAYLOAD_BYTES + 1))
    assert info.value.reason == "payload: too large"


def test_largest_legal_messages_fit_the_size_limit():
    big_wp = [Waypoint(-9999999.123, 9999999.123, -999999.5)] * messages.MAX_WAYPOINTS
    plan = Plan(1e9, 1e-3, [(-9999999.123, 9999999.123)] * messages.MAX_PLAN_POINTS)
    intent = Intent("r" * 64, 65535, 1e9, 400.0, big_wp, 100, plan, [-1.0] * messages.MAX_QUEUED)
    params = {f"k{i:062d}": "é" * 256 for i in range(messages.MAX_SETTINGS)}
    cfg = AgentConfig("r" * 64, 65535, 400.0, 1e5, big_wp[0], big_wp, True, "x" * 32, "predict", 1e9, 1.0, params,
                      ClockSettings("realtime", 3600.0), GeoOrigin(-89.0, -180.0, -1000.0))
    for msg in (intent, cfg):
        assert decode(encode(msg)) == msg
        assert len(encode(msg)) < MAX_PAYLOAD_BYTES


def test_reasons_are_stable_and_details_carry_the_value():
    with pytest.raises(DecodeError) as info:
        decode(mutated(CMD, turn_rate=3.5))
    assert info.value.reason == "Command.turn_rate: out of range"
    assert "3.5" in info.value.detail and "[-1.0, 1.0]" in info.value.detail


# --- encode-side validation ---------------------------------------------------------------------
@pytest.mark.parametrize(
    "msg,reason",
    [
        (Command("r", 1, 0.0, float("nan"), 0.0, "ok"), "Command.turn_rate: not finite"),
        (Command("r", 1, 0.0, 2.0, 0.0, "ok"), "Command.turn_rate: out of range"),
        (Command("r/x", 1, 0.0, 0.0, 0.0, "ok"), "Command.run: bad format"),
        (Command("r", True, 0.0, 0.0, 0.0, "ok"), "Command.ac_id: expected int"),
        (Intent("r", 1, 0.0, 50.0, [], 1, None, []), "Intent.next_wp: beyond end of route"),
        (Intent("r", 1, 0.0, 50.0, [(0.0, 0.0, 0.0)], 0, None, []), "Intent.route[0]: expected map"),
        (Tick("r", 10**400, 0), "Tick.t: out of range"),
        (Plan(0.0, 1.0, np.zeros((1001, 2))), "Plan.xy: too long"),
        (Plan(0.0, 1.0, np.zeros((5, 3))), "Plan.xy: expected packed float64"),
        (Plan(0.0, 1.0, [(0.0, 1.0), (2.0,)]), "Plan.xy: expected packed float64"),
        (Plan(0.0, 1.0, np.array([[0.0, 1.0], [np.nan, 0.0]])), "Plan.xy[1][0]: not finite"),
        (Plan(0.0, 1.0, [(0.0, 2e7)]), "Plan.xy[0][1]: out of range"),
        (Plan(0.0, 1.0, np.zeros((3, 2), dtype=bool)), "Plan.xy: expected packed float64"),
    ],
)
def test_encode_validates(msg, reason):
    with pytest.raises(EncodeError) as info:
        encode(msg)
    assert info.value.reason == reason


def test_encode_without_validation_and_unpackable_values():
    data = encode(Command("r", 1, 0.0, float("nan"), 0.0, "ok"), validate=False)
    with pytest.raises(DecodeError, match="not finite"):
        decode(data)
    with pytest.raises(EncodeError) as info:
        encode(Command("r", 1, 0.0, 0.0, 0.0, object()), validate=False)
    assert info.value.reason == "payload: cannot pack"
    with pytest.raises(TypeError):
        encode({"v": SCHEMA_VERSION, "type": "Command"})


# --- DecodeStats / safe_decode ----------------------------------------------------------------------
def test_safe_decode_counts_logs_and_returns_none():
    stats = DecodeStats()
    lines: list[str] = []
    assert safe_decode(encode(CMD), Command, stats, lines.append) == CMD
    assert safe_decode(b"\xc1", Command, stats, lines.append) is None
    assert safe_decode(mutated(CMD, turn_rate=NAN), Command, stats, lines.append) is None
    assert safe_decode(encode(Tick("r", 0.0, 1)), Command, stats, lines.append) is None
    assert safe_decode(None, None, stats, lines.append) is None
    assert stats.accepted == 1
    assert stats.snapshot() == {
        "payload: malformed msgpack": 1,
        "Command.turn_rate: not finite": 1,
        "type: expected Command": 1,
        "payload: expected bytes": 1,
    }
    assert stats.total_rejected == 4
    assert len(lines) == 4 and "Command.turn_rate: not finite" in lines[1]


def test_safe_decode_folds_indices_and_rate_limits_logging(caplog):
    stats = DecodeStats()
    logger = logging.getLogger("test.receiver")
    with caplog.at_level(logging.WARNING, logger="test.receiver"):
        for i in range(30):
            bad = nested(INTENT, ["queued_turn_rates", i % 3], NAN)
            assert safe_decode(bad, Intent, stats, logger, key="daa/r/ac/1/intent") is None
    assert stats.snapshot() == {"Intent.queued_turn_rates[]: not finite": 30}
    assert stats["Intent.queued_turn_rates[2]: not finite"] == 30
    records = [r for r in caplog.records if r.name == "test.receiver"]
    assert len(records) == codec.LOG_FIRST_N
    assert "daa/r/ac/1/intent" in records[0].getMessage()


def test_safe_decode_swallows_internal_errors(monkeypatch, caplog):
    def broken(data, expected=None):
        raise RuntimeError("codec bug")

    monkeypatch.setattr(codec, "decode", broken)
    stats = DecodeStats()
    with caplog.at_level(logging.ERROR):
        assert safe_decode(b"x", None, stats) is None
    assert stats.snapshot() == {codec.INTERNAL_ERROR: 1}


# --- keys ----------------------------------------------------------------------------------------
def test_keys():
    assert keys.percept("r1", 3) == "daa/r1/ac/3/percept"
    assert keys.intent("r1", 3) == "daa/r1/ac/3/intent"
    assert keys.intent_all("r1") == "daa/r1/ac/*/intent"
    assert keys.cmd("r1", 3) == "daa/r1/ac/3/cmd"
    assert keys.cmd_all("r1") == "daa/r1/ac/*/cmd"
    assert keys.config("r1", 3) == "daa/r1/ac/3/config"
    assert keys.tick("r1") == "daa/r1/tick"
    assert keys.control("r1") == "daa/r1/control"
    assert keys.events("r1") == "daa/r1/events"
    assert keys.alive("r1", 3) == "daa/r1/ac/3/alive"
    assert keys.alive_all("r1") == "daa/r1/ac/*/alive"
    assert keys.run_all("r1") == "daa/r1/**"
    for ac in (0, 1, 65535):
        assert key_expr_matches(keys.intent_all("r1"), keys.intent("r1", ac))
        assert key_expr_matches(keys.cmd_all("r1"), keys.cmd("r1", ac))
        assert key_expr_matches(keys.alive_all("r1"), keys.alive("r1", ac))
        assert keys.parse_ac(keys.intent("r1", ac)) == ac
    assert not key_expr_matches(keys.intent_all("r1"), keys.cmd("r1", 3))
    assert not key_expr_matches(keys.intent_all("r1"), keys.intent("r2", 3))
    assert keys.parse_ac(keys.tick("r1")) is None
    assert keys.parse_ac("daa/r1/ac/007/intent") is None
    assert keys.parse_ac("daa/r1/ac/99999/intent") is None


@pytest.mark.parametrize("run", ["", "a/b", "*", "**", "a b", "x" * 65, 5, None])
def test_keys_reject_bad_run_ids(run):
    with pytest.raises(ValueError):
        keys.percept(run, 1)


@pytest.mark.parametrize("ac", [-1, 65536, True, 1.0, "1", None])
def test_keys_reject_bad_ac_ids(ac):
    with pytest.raises(ValueError):
        keys.cmd("r", ac)


# --- bus ------------------------------------------------------------------------------------------
MATCHES = [
    ("a/b/c", "a/b/c", True),
    ("a/b/c", "a/b", False),
    ("a/b", "a/b/c", False),
    ("a/*/c", "a/b/c", True),
    ("a/*/c", "a/c", False),
    ("a/*/c", "a/b/x/c", False),
    ("a/*", "a/b", True),
    ("a/*", "a", False),
    ("a/*", "a/b/c", False),
    ("*", "a", True),
    ("*", "a/b", False),
    ("a/**", "a", True),
    ("a/**", "a/b", True),
    ("a/**", "a/b/c/d", True),
    ("a/**", "b/a", False),
    ("**", "a", True),
    ("**", "a/b/c", True),
    ("**/c", "c", True),
    ("**/c", "a/b/c", True),
    ("**/c", "a/b/c/d", False),
    ("a/**/c", "a/c", True),
    ("a/**/c", "a/b/c", True),
    ("a/**/c", "a/b/x/c", True),
    ("a/**/c", "a/b/x/d", False),
    ("a/**/c/**", "a/x/c/y/c", True),
    ("*/**", "a", True),
    ("*/**", "a/b/c", True),
    ("a/*/**/d", "a/b/d", True),
    ("a/*/**/d", "a/d", False),
    ("daa/*/ac/*/intent", "daa/r1/ac/3/intent", True),
    ("daa/*/ac/*/intent", "daa/r1/ac/3/state", False),
    ("daa/r1/**", "daa/r1/ac/3/state", True),
    ("ab", "a", False),
    ("a", "ab", False),
]


@pytest.mark.parametrize("expr,key,expected", MATCHES)
def test_key_expr_matching(expr, key, expected):
    assert key_expr_matches(expr, key) is expected
    bus = InMemoryBus()
    got = []
    bus.subscribe(expr, lambda k, p: got.append((k, p)))
    bus.publish(key, b"x")
    assert got == ([(key, b"x")] if expected else [])


@pytest.mark.parametrize("expr", ["", "/a", "a/", "a//b", "a*", "a/b*c", "a/**/**", "**/*", "a#b", "a?b", "$*", 3])
def test_invalid_key_exprs(expr):
    with pytest.raises(ValueError):
        validate_key_expr(expr)
    with pytest.raises((ValueError, TypeError)):
        InMemoryBus().subscribe(expr, lambda k, p: None)


def test_publish_needs_a_concrete_key_and_bytes():
    bus = InMemoryBus()
    for key in ("a/*", "a/**", "a//b"):
        with pytest.raises(ValueError):
            bus.publish(key, b"x")
    with pytest.raises(TypeError):
        bus.publish("a/b", "text")
    bus.publish("a/b", bytearray(b"ok"))  # bytes-like is fine


def test_bus_satisfies_the_protocol():
    bus = InMemoryBus()
    assert isinstance(bus, Bus)
    sub = bus.subscribe("a", lambda k, p: None)
    assert isinstance(sub, Subscription)


def test_callback_exception_is_isolated(caplog):
    bus = InMemoryBus()
    got = []

    def bad(key, payload):
        raise RuntimeError("subscriber bug")

    bus.subscribe("a/*", lambda k, p: got.append(("first", k)))
    bus.subscribe("a/*", bad)
    bus.subscribe("a/**", lambda k, p: got.append(("third", k)))
    with caplog.at_level(logging.ERROR, logger="bus_schemas.bus"):
        bus.publish("a/b", b"1")
        bus.publish("a/c", b"2")
    assert got == [("first", "a/b"), ("third", "a/b"), ("first", "a/c"), ("third", "a/c")]
    assert bus.callback_errors == 2
    assert sum("subscriber bug" in r.exc_text for r in caplog.records if r.exc_text) == 2


def test_delivery_in_publish_order_even_when_callbacks_publish():
    bus = InMemoryBus()
    log: list[tuple[str, str, bytes]] = []

    def relay(key, payload):
        log.append(("relay", key, payload))
        if payload == b"1":
            bus.publish("x/out", b"reply-to-1")  # published during delivery of b"1"

    bus.subscribe("x/in", relay)
    bus.subscribe("x/*", lambda k, p: log.append(("watcher", k, p)))
    bus.publish("x/in", b"1")
    bus.publish("x/in", b"2")
    # The watcher sees "1" before the reply that was published while "1" was being delivered.
    assert log == [
        ("relay", "x/in", b"1"),
        ("watcher", "x/in", b"1"),
        ("watcher", "x/out", b"reply-to-1"),
        ("relay", "x/in", b"2"),
        ("watcher", "x/in", b"2"),
    ]


def test_many_messages_keep_order():
    bus = InMemoryBus()
    got = []
    bus.subscribe("**", lambda k, p: got.append(p))
    payloads = [str(i).encode() for i in range(500)]
    for p in payloads:
        bus.publish(f"k/{int(p) % 7}", p)
    assert got == payloads


def test_undeclare_and_close():
    bus = InMemoryBus()
    got = []
    subs = {}

    def once(key, payload):
        got.append(("once", payload))
        subs["once"].undeclare()  # undeclare from inside its own callback
        subs["other"].undeclare()  # and another one's, before it is reached for this message

    subs["once"] = bus.subscribe("t", once)
    subs["other"] = bus.subscribe("t", lambda k, p: got.append(("other", p)))
    keep = bus.subscribe("t", lambda k, p: got.append(("keep", p)))
    bus.publish("t", b"1")
    bus.publish("t", b"2")
    subs["once"].undeclare()  # idempotent
    assert got == [("once", b"1"), ("keep", b"1"), ("keep", b"2")]
    bus.close()
    bus.close()  # idempotent
    assert bus.closed
    with pytest.raises(RuntimeError):
        bus.publish("t", b"3")
    with pytest.raises(RuntimeError):
        bus.subscribe("t", lambda k, p: None)
    keep.undeclare()  # harmless after close


def test_bus_carries_encoded_messages_end_to_end():
    bus = InMemoryBus()
    stats = DecodeStats()
    intents = {}

    def on_intent(key, payload):
        msg = safe_decode(payload, Intent, stats, key=key)
        if msg is not None:
            intents[keys.parse_ac(key)] = msg

    bus.subscribe(keys.intent_all("r1"), on_intent)
    for ac in (1, 2):
        bus.publish(keys.intent("r1", ac), encode(dataclasses.replace(INTENT, ac_id=ac)))
    bus.publish(keys.intent("r1", 3), b"\x00garbage")
    bus.publish(keys.intent("r2", 4), encode(INTENT))  # other run: not delivered
    assert sorted(intents) == [1, 2] and intents[2].ac_id == 2
    assert stats.accepted == 2 and stats.total_rejected == 1


# --- units --------------------------------------------------------------------------------------------
def test_units_constants():
    assert units.FT == 0.3048
    assert units.NM == 1852.0
    assert units.KT == 1852.0 / 3600.0
    assert abs(units.KT - 0.514444) < 1e-6
    assert units.DEG == math.pi / 180.0
    assert 250 * units.KT == pytest.approx(128.6111, abs=1e-4)


@pytest.mark.parametrize(
    "heading,sigma",
    [(0.0, math.pi / 2), (90.0, 0.0), (180.0, -math.pi / 2), (270.0, -math.pi), (45.0, math.pi / 4)],
)
def test_heading_conversions(heading, sigma):
    assert units.aviation_heading_deg_to_sigma(heading) == pytest.approx(sigma)
    assert units.sigma_to_aviation_heading_deg(sigma) == pytest.approx(heading)


def test_heading_wraps_to_0_360():
    for s in np.linspace(-20.0, 20.0, 401):
        h = units.sigma_to_aviation_heading_deg(float(s))
        assert 0.0 <= h < 360.0
        assert math.cos(units.aviation_heading_deg_to_sigma(h) - s) == pytest.approx(1.0)
    assert units.sigma_to_aviation_heading_deg(math.pi / 2 + 1e-17) == 0.0  # not 360.0
    h = units.sigma_to_aviation_heading_deg(math.pi / 2 + 2 * math.pi)  # north, one turn later
    assert 0.0 <= h < 360.0 and min(h, 360.0 - h) < 1e-9
    arr = units.sigma_to_aviation_heading_deg(np.array([0.0, math.pi / 2, math.pi, -math.pi / 2]))
    assert np.allclose(arr, [90.0, 0.0, 270.0, 180.0]) and np.all((arr >= 0) & (arr < 360))
    assert np.allclose(units.aviation_heading_deg_to_sigma(np.array([0.0, 90.0])), [math.pi / 2, 0.0])
    assert isinstance(units.aviation_heading_deg_to_sigma(30), float)


# --- package hygiene ------------------------------------------------------------------------------
def test_bus_schemas_imports_nothing_from_agent_or_world():
    pkg = pathlib.Path(messages.__file__).parent
    for path in pkg.glob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""] if node.level == 0 else []
            else:
                continue
            for name in names:
                assert name.split(".")[0] not in ("agent", "world", "daa"), f"{path.name} imports {name}"


def test_every_list_and_map_field_is_bounded():
    # The codec refuses to build a spec for an unbounded list/map; check the rule table is in use.
    assert codec._STRUCTS[Plan].fields["xy"].rule.max_len == messages.MAX_PLAN_POINTS
    assert codec._STRUCTS[Intent].fields["route"].rule.max_len == messages.MAX_WAYPOINTS
    assert codec._STRUCTS[AgentConfig].fields["settings"].rule.max_len == messages.MAX_SETTINGS
