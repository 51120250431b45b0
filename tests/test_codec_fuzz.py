"""Fuzzing the decoder: for ANY payload, decode returns a valid message or raises DecodeError.

Deterministic: hypothesis runs with derandomize=True and no example database, and the seed corpus
of valid messages is built from a fixed random seed. Hypothesis examples per test are in
EXAMPLES (10,500 fuzz examples); the mutation tests also check the payload after every
intermediate mutation, so about 16,600 payloads are checked in all (test_zz_fuzz_volume asserts
at least 10,000):

- random bytes;
- random msgpack objects (scalars, lists, maps, some with message-like keys);
- message-shaped maps (right header, field names of a real message, wild values);
- byte-level mutations of valid encodings (bit flips, truncation, insertion, deletion, splices);
- structural mutations of valid encodings (field deletions, type swaps, NaN/inf injection, huge
  values, wrong version, wrong type name, extra fields, over-long lists, int/float/bool swaps).

Mutations start from CORPUS, valid messages of every type with edge values (bounds, -0.0,
subnormals, maximal lengths); drawing from it is much cheaper than generating a message per
example, and the mutators read their decisions off one drawn byte string ("tape") instead of
making many small draws, because hypothesis' per-draw overhead dominates here. That keeps the file
at about 15 s of CPU. The round-trip property runs over both CORPUS and hypothesis-generated valid
messages.
"""
from __future__ import annotations

import copy
import dataclasses
import math
import random
import string
import struct

import msgpack
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bus_schemas import codec as codec_module
from bus_schemas.codec import DecodeError, EncodeError, decode, encode
from bus_schemas.messages import (
    EVENT_KINDS,
    MESSAGE_TYPES,
    RUN_CONTROL_KINDS,
    AgentConfig,
    ClockSettings,
    GeoOrigin,
    AircraftState,
    Assignment,
    Command,
    SitlConfig,
    SitlState,
    SitlStep,
    Event,
    Intent,
    JoinRequest,
    SCHEMA_VERSION as V,
    Observation,
    PassingSide,
    Percept,
    Plan,
    RunControl,
    Tick,
    Waypoint,
)

EXAMPLES = {
    "random_bytes": 2000,
    "random_objects": 1500,
    "message_shaped": 2000,
    "byte_mutations": 2500,
    "structural_mutations": 2500,
    "round_trip": 300,  # valid messages; not counted in the 10,000
    "encode_mutations": 1500,  # messages with one odd field value, encoded both ways; not counted either
}
FUZZ_TOTAL = sum(v for k, v in EXAMPLES.items() if k not in ("round_trip", "encode_mutations"))
assert FUZZ_TOTAL >= 10_000


def fuzz_settings(n: int):
    return settings(
        max_examples=n,
        derandomize=True,
        database=None,
        deadline=None,
        suppress_health_check=(HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.large_base_example),
    )


TYPE_NAMES = [cls.__name__ for cls in MESSAGE_TYPES]
FIELD_NAMES = sorted({f.name for cls in MESSAGE_TYPES for f in dataclasses.fields(cls)})
EXPECTED = st.sampled_from([None, *MESSAGE_TYPES])


CHECKED = {"payloads": 0, "accepted": 0}


@pytest.fixture(autouse=True)
def _full_decode(monkeypatch):
    """Fuzzing the decoder: every decode unpacks and checks (``codec._Encoded`` would hand the
    sender's own message back for the bytes it just encoded)."""
    monkeypatch.setattr(codec_module, "_ENCODED", codec_module._Encoded(size=0))


def check_payload(data: bytes, expected=None):
    """The property: a valid message of a known (and the expected) type, or a DecodeError with a reason."""
    CHECKED["payloads"] += 1
    tree = tree_outcome(data, expected)
    try:
        msg = decode(data, expected)
    except DecodeError as e:
        assert tree == ("rejected", e.reason), (tree, e.reason)  # the fast path never changes a verdict
        assert isinstance(e.reason, str) and e.reason.strip(), repr(e)
        assert ": " in e.reason, e.reason  # "<field>: <problem>"
        return None
    assert type(msg) in MESSAGE_TYPES
    assert tree == ("accepted", bits(msg)), tree  # nor the value
    if expected is not None:
        assert type(msg) is expected
    # Accepted means valid: it re-encodes under full validation and decodes to the same thing.
    assert decode(encode(msg)) == msg
    CHECKED["accepted"] += 1
    return msg


def tree_outcome(data: bytes, expected):
    """What the codec's tree walk alone (no compiled fast path) makes of a payload."""
    try:
        return ("accepted", bits(codec_module._decode(data, expected, fast=False)))
    except DecodeError as e:
        return ("rejected", e.reason)


def bits(obj):
    """A message with every float replaced by its bit pattern (for bit-exact comparison)."""
    if dataclasses.is_dataclass(obj):
        return [type(obj).__name__] + [bits(getattr(obj, f.name)) for f in dataclasses.fields(obj)]
    if isinstance(obj, (list, tuple)):
        return [bits(v) for v in obj]
    if isinstance(obj, dict):
        return [(k, bits(v)) for k, v in obj.items()]
    if isinstance(obj, float):
        return struct.pack("<d", obj)
    if type(obj).__name__ == "ndarray":  # packed points (wire format 4), point by point
        return [bits(v) for v in obj.tolist()]
    return obj


# --- the seed corpus: valid messages with edge values, from a fixed seed -------------------------------
RUN_CHARS = string.ascii_letters + string.digits + "_-"
PARAM_CHARS = string.ascii_letters + string.digits + "_"
# logic names this process does not know: their settings are any map (a known one is checked by its model)
OTHER_LOGICS = ("ext", "x" * 32, "a_b-c9")
POLICY_NAMES = ("common", "delay", "predict")


def build_corpus(per_type: int = 30, seed: int = 20240601) -> list:
    rng = random.Random(seed)

    def num(lo, hi, open_lo=False):
        r = rng.random()
        if r < 0.08 and not open_lo:
            return lo
        if r < 0.16:
            return hi
        if r < 0.22 and lo <= 0.0 <= hi and not open_lo:
            return -0.0
        if r < 0.28:
            return 5e-324 if lo <= 0.0 else math.nextafter(lo, math.inf)
        if r < 0.34:
            return float(rng.randint(int(max(lo, -1e6)) + 1, int(min(hi, 1e6))))
        return rng.uniform(lo, hi) if rng.random() < 0.5 else rng.uniform(lo, hi) * 10 ** rng.randint(-12, 0)

    def length(max_len, min_len=0):
        r = rng.random()
        return max_len if r < 0.05 else min_len if r < 0.15 else rng.randint(min_len, min(max_len, 12))

    def run():
        return "".join(rng.choice(RUN_CHARS) for _ in range(64 if rng.random() < 0.1 else rng.randint(1, 10)))

    def session():
        return "".join(rng.choice(RUN_CHARS) for _ in range(32 if rng.random() < 0.1 else rng.randint(1, 16)))

    def ac():
        return rng.choice([0, 65535, rng.randint(0, 65535), rng.randint(0, 20)])

    def text(min_len=0, max_len=256):
        n = max_len if rng.random() < 0.05 else rng.randint(min_len, min(max_len, 30))
        pool = string.printable + "éλ✈\u0000\U0001F6E9"
        return "".join(rng.choice(pool) for _ in range(n))

    def t():
        return num(0.0, 1e9)

    def xy():
        return num(-1e7, 1e7)

    def z():
        return num(-1e3, 1e5)

    def sigma():
        return num(-1e6, 1e6) if rng.random() < 0.2 else num(-math.pi, math.pi)

    def speed():
        return num(0.0, 400.0, open_lo=True)

    def turn():
        return num(-1.0, 1.0)

    def wp():
        return Waypoint(xy(), xy(), sigma())

    def plan():
        return Plan(t(), num(0.0, 1e3, open_lo=True), [(xy(), xy()) for _ in range(length(1000, 1))])

    def param():
        return rng.choice([num(-1e12, 1e12), rng.randint(-(2**63), 2**64 - 1), text(0, 40), rng.random() < 0.5])

    def params():
        keys = [rng.choice(string.ascii_letters + "_") + "".join(rng.choice(PARAM_CHARS) for _ in range(rng.randint(0, 63)))
                for _ in range(length(64))]
        return {k: param() for k in dict.fromkeys(keys)}  # ordered dedupe: no set, no hash-seed dependence

    def observation():
        observer = ac()
        return Observation(run(), observer, (observer + rng.randint(1, 65535)) % 65536, t(), xy(), xy(), z(),
                           num(-1e3, 1e3), num(-1e3, 1e3))

    def percept():
        me, when, r = ac(), t(), run()
        targets = dict.fromkeys((me + rng.randint(1, 65535)) % 65536 for _ in range(length(20)))
        return Percept(r, me, when, AircraftState(r, me, when, xy(), xy(), z(), sigma(), speed(), turn()),
                       [Observation(r, me, j, when, xy(), xy(), z(), num(-1e3, 1e3), num(-1e3, 1e3)) for j in targets])

    def passing_side(other=None, until=1e9):
        a = rng.uniform(-math.pi, math.pi)
        return PassingSide(ac() if other is None else other, rng.choice([-1, 1]), math.cos(a), math.sin(a),
                           rng.choice([0.0, until, until * rng.random()]))

    def intent():
        route = [wp() for _ in range(length(100))]
        me, when = ac(), t()
        others = dict.fromkeys((me + rng.randint(1, 65535)) % 65536 for _ in range(length(5)))
        return Intent(run(), me, when, speed(), route, rng.randint(0, len(route)),
                      plan() if rng.random() < 0.7 else None, [turn() for _ in range(length(100))],
                      sides=[passing_side(o, when) for o in others])

    makers = {
        Waypoint: wp,
        PassingSide: passing_side,
        ClockSettings: lambda: ClockSettings(rng.choice(["lockstep", "realtime"]), num(0.0, 3600.0, open_lo=True)),
        GeoOrigin: lambda: GeoOrigin(num(-89.0, 89.0), num(-180.0, 180.0), num(-1000.0, 20000.0)),
        Plan: plan,
        AircraftState: lambda: AircraftState(run(), ac(), t(), xy(), xy(), z(), sigma(), speed(), turn()),
        Observation: observation,
        Percept: percept,
        Intent: intent,
        Command: lambda: Command(run(), ac(), t(), turn(), num(0.0, 10.0), text()),
        Tick: lambda: Tick(run(), t(), rng.choice([0, 2**63 - 1, rng.randint(0, 10**6)])),
        AgentConfig: lambda: AgentConfig(
            run(), ac(), speed(), z(), wp(), [wp() for _ in range(length(100))], rng.random() < 0.5,
            rng.choice(OTHER_LOGICS), rng.choice(POLICY_NAMES), num(0.0, 60.0), num(0.0, 1.0, open_lo=True), params(),
            rng.choice([None, ClockSettings(rng.choice(["lockstep", "realtime"]), num(0.0, 3600.0, open_lo=True))]),
            rng.choice([None, GeoOrigin(num(-89.0, 89.0), num(-180.0, 180.0), num(-1000.0, 20000.0))])),
        RunControl: lambda: RunControl(run(), rng.choice(sorted(RUN_CONTROL_KINDS)), t(),
                                       num(0.0, 1e3, open_lo=True), rng.choice([0, 2**64 - 1, rng.getrandbits(64)])),
        Event: lambda: Event(run(), t(), rng.choice(sorted(EVENT_KINDS)), rng.choice([None, ac()]), text()),
        JoinRequest: lambda: JoinRequest(run(), session()),
        Assignment: lambda: Assignment(run(), session(), rng.choice([None, ac()]), text()),
        SitlConfig: lambda: SitlConfig(run(), ac(), xy(), xy(), z(), sigma(), speed(), num(-89.0, 89.0),
                                       num(-180.0, 180.0), num(-1000.0, 20000.0), num(0.0, 60.0),
                                       rng.choice(["DHC6", "c172x", "a-b_c.d"])),
        SitlStep: lambda: SitlStep(run(), ac(), t(), num(0.0, 1e3, open_lo=True), rng.choice([0, 2**63 - 1, rng.randint(0, 10**6)])),
        SitlState: lambda: SitlState(run(), ac(), t(), xy(), xy(), z(), sigma(), speed(),
                                     *(rng.choice([0, 2**63 - 1, rng.randint(0, 10**6)]) for _ in range(3))),
    }
    assert set(makers) == set(MESSAGE_TYPES)
    return [makers[cls]() for cls in MESSAGE_TYPES for _ in range(per_type)]


CORPUS = build_corpus()
CORPUS_BYTES = [encode(m) for m in CORPUS]  # encode validates: the corpus is all valid
BY_TYPE = {cls: [b for m, b in zip(CORPUS, CORPUS_BYTES) if type(m) is cls] for cls in MESSAGE_TYPES}
corpus_payloads = st.sampled_from(CORPUS_BYTES)


def test_corpus_round_trips_bit_exact():
    assert {type(m) for m in CORPUS} == set(MESSAGE_TYPES)
    for msg, data in zip(CORPUS, CORPUS_BYTES):
        back = decode(data, type(msg))
        assert back == msg and bits(back) == bits(msg)
        assert encode(back) == data


# --- the compiled encoder against the tree ------------------------------------------------------------
def encode_outcome(msg, fast: bool):
    try:
        return ("bytes", encode(msg, fast=fast))
    except EncodeError as e:
        return ("refused", e.reason)


def with_numpy_floats(msg):
    """The same message with every float field a numpy float64 (as the world's arithmetic gives)."""
    import numpy as np

    if not dataclasses.is_dataclass(msg):
        return msg
    changes = {}
    for f in dataclasses.fields(msg):
        v = getattr(msg, f.name)
        if type(v) is float:
            changes[f.name] = np.float64(v)
        elif dataclasses.is_dataclass(v):
            changes[f.name] = with_numpy_floats(v)
        elif type(v) is list and v and dataclasses.is_dataclass(v[0]):
            changes[f.name] = [with_numpy_floats(x) for x in v]
    return dataclasses.replace(msg, **changes)


def test_the_compiled_encoder_gives_the_trees_bytes_for_every_valid_message():
    for msg, data in zip(CORPUS, CORPUS_BYTES):
        assert encode(msg, fast=False) == data
        assert encode(with_numpy_floats(msg)) == data  # numpy floats go on the wire as the same floats


def _odd_values():
    import numpy as np

    class SubFloat(float):
        pass

    return [math.nan, math.inf, -math.inf, 1e30, -1e30, 0.0, -0.0, 5e-324, 1, 0, -1, 2**70, True, False, None,
            "", "x" * 300, "ok", [], [1.0], (1.0, 2.0), {}, np.float64(0.5), np.float64(math.nan), np.int64(3),
            np.float32(0.25), SubFloat(0.5), b"bytes"]


@fuzz_settings(EXAMPLES["encode_mutations"])
@given(st.sampled_from(CORPUS), st.data())
def test_the_compiled_encoder_refuses_or_accepts_exactly_as_the_tree(msg, data):
    """One field (or a field of the first nested message) set to an odd value: the compiled
    encoder and the tree give the same bytes, or refuse it with the same reason."""
    target = msg
    nested = [f.name for f in dataclasses.fields(msg)
              if dataclasses.is_dataclass(getattr(msg, f.name)) or
              (type(getattr(msg, f.name)) is list and getattr(msg, f.name)
               and dataclasses.is_dataclass(getattr(msg, f.name)[0]))]
    path = data.draw(st.sampled_from([None, *nested]))
    if path is not None:
        inner = getattr(msg, path)
        target = inner[0] if type(inner) is list else inner
    field = data.draw(st.sampled_from([f.name for f in dataclasses.fields(target)]))
    odd = data.draw(st.sampled_from(_odd_values()))
    changed = dataclasses.replace(target, **{field: odd})
    if path is not None:
        inner = getattr(msg, path)
        changed = dataclasses.replace(msg, **{path: [changed, *inner[1:]] if type(inner) is list else changed})
    assert encode_outcome(changed, fast=True) == encode_outcome(changed, fast=False)


# --- hypothesis-generated valid messages ---------------------------------------------------------------
def finite(lo: float, hi: float, **kw):
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False, **kw)


run_ids = st.text(alphabet=RUN_CHARS, min_size=1, max_size=64)
ac_ids = st.integers(0, 65535)
times = finite(0.0, 1e9)
steps = finite(0.0, 1e3, exclude_min=True)
coords = finite(-1e7, 1e7)
alts = finite(-1e3, 1e5)
sigmas = finite(-1e6, 1e6)
speeds = finite(0.0, 400.0, exclude_min=True)
turns = finite(-1.0, 1.0)
texts = st.text(max_size=40)
waypoints = st.builds(Waypoint, coords, coords, sigmas)
plans = st.builds(Plan, times, steps, st.lists(st.tuples(coords, coords), min_size=1, max_size=20))
param_values = st.one_of(finite(-1e12, 1e12), st.integers(-(2**63), 2**64 - 1), texts, st.booleans())
param_keys = st.from_regex(r"[A-Za-z_][A-Za-z0-9_]{0,20}", fullmatch=True)


@st.composite
def intents(draw):
    route = draw(st.lists(waypoints, max_size=6))
    return Intent(
        draw(run_ids), draw(ac_ids), draw(times), draw(speeds), route,
        draw(st.integers(0, len(route))), draw(st.none() | plans), draw(st.lists(turns, max_size=8)),
    )


@st.composite
def observations(draw):
    observer = draw(ac_ids)
    target = (observer + draw(st.integers(1, 65535))) % 65536
    vel = finite(-1e3, 1e3)
    return Observation(draw(run_ids), observer, target, draw(times), draw(coords), draw(coords),
                       draw(alts), draw(vel), draw(vel))


@st.composite
def percepts(draw):
    me, when, r = draw(ac_ids), draw(times), draw(run_ids)
    targets = draw(st.lists(st.integers(1, 65535), max_size=5, unique=True))
    vel = finite(-1e3, 1e3)
    return Percept(r, me, when, AircraftState(r, me, when, draw(coords), draw(coords), draw(alts), draw(sigmas),
                                              draw(speeds), draw(turns)),
                   [Observation(r, me, (me + k) % 65536, when, draw(coords), draw(coords), draw(alts), draw(vel),
                                draw(vel)) for k in targets])


valid_messages = st.one_of(
    waypoints,
    plans,
    st.builds(AircraftState, run_ids, ac_ids, times, coords, coords, alts, sigmas, speeds, turns),
    observations(),
    percepts(),
    intents(),
    st.builds(Command, run_ids, ac_ids, times, turns, finite(0.0, 10.0), texts),
    st.builds(Tick, run_ids, times, st.integers(0, 2**63 - 1)),
    st.builds(
        AgentConfig, run_ids, ac_ids, speeds, alts, waypoints, st.lists(waypoints, max_size=4),
        st.booleans(), st.sampled_from(OTHER_LOGICS), st.sampled_from(POLICY_NAMES),
        finite(0.0, 60.0), finite(0.0, 1.0, exclude_min=True),
        st.dictionaries(param_keys, param_values, max_size=5),
    ),
    st.builds(RunControl, run_ids, st.sampled_from(sorted(RUN_CONTROL_KINDS)), times, steps,
              st.integers(0, 2**64 - 1)),
    st.builds(Event, run_ids, times, st.sampled_from(sorted(EVENT_KINDS)), st.none() | ac_ids, texts),
)


@fuzz_settings(EXAMPLES["round_trip"])
@given(valid_messages)
def test_valid_messages_round_trip(msg):
    back = decode(encode(msg), type(msg))
    assert back == msg
    assert bits(back) == bits(msg)
    # the exact encoder (the messages the codec hands back in-process) accepts only messages in the
    # form decode gives: type for type, so its acceptance of the decoded message itself is expected
    for m in (msg, back):
        try:
            codec_module._EXACT_ENC[type(m)](m)
        except codec_module.Unfit:
            assert m is not back or type(m) is AgentConfig
            continue
        assert typed(m) == typed(back)


def typed(obj):
    """Nested (type, value): equal only when every value has the same type too."""
    if dataclasses.is_dataclass(obj):
        return (type(obj).__name__, [typed(getattr(obj, f.name)) for f in dataclasses.fields(obj)])
    if isinstance(obj, (list, tuple, dict)):
        items = obj.items() if isinstance(obj, dict) else enumerate(obj)
        return (type(obj).__name__, [(k, typed(v)) for k, v in items])
    if type(obj).__name__ == "ndarray":
        return ("ndarray", str(obj.dtype), obj.shape, obj.flags.writeable, obj.flags.c_contiguous, bits(obj))
    return (type(obj).__name__, bits(obj))


# --- random payloads -------------------------------------------------------------------------------
@fuzz_settings(EXAMPLES["random_bytes"])
@given(st.binary(max_size=600), EXPECTED)
def test_random_bytes(data, expected):
    check_payload(data, expected)


SPECIAL = [1e308, -1e308, 5e-324, -0.0, float("nan"), float("inf"), float("-inf"), 2**53 + 1, 2**64 - 1,
           -(2**63), 65535, 65536, -1, 0, 1, 400.0, 400.0000001, 1.0000001, -1.0, "", "start", "Command", "r"]
wild_scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(2**63), 2**64 - 1),
    st.floats(),  # includes nan, +-inf, subnormals, -0.0
    st.text(max_size=40),
    st.binary(max_size=20),
    st.sampled_from(SPECIAL),
)
wild_values = st.one_of(
    wild_scalars,
    st.lists(wild_scalars, max_size=4),
    st.dictionaries(st.sampled_from(FIELD_NAMES), wild_scalars, max_size=3),
)
map_keys = st.one_of(st.sampled_from(["v", "type", *FIELD_NAMES]), st.text(max_size=6))


@fuzz_settings(EXAMPLES["random_objects"])
@given(
    st.one_of(
        wild_values,
        st.lists(wild_values, max_size=4),
        st.dictionaries(map_keys, wild_values, max_size=10),
        st.builds(lambda d, v, t: {**d, "v": v, "type": t}, st.dictionaries(map_keys, wild_values, max_size=10),
                  st.sampled_from([V, V, V + 1, True]), st.sampled_from(TYPE_NAMES)),
    ),
    EXPECTED,
)
def test_random_msgpack_objects(obj, expected):
    check_payload(msgpack.packb(obj, use_bin_type=True), expected)


class Tape:
    """Reads decisions off a hypothesis-drawn byte string (one draw per example keeps hypothesis'
    per-draw overhead out of the loop; shrinking still works on the bytes). Exhausted -> zeros."""

    def __init__(self, data: bytes):
        self.data = data
        self.i = 0

    def byte(self) -> int:
        if self.i >= len(self.data):
            return 0
        self.i += 1
        return self.data[self.i - 1]

    def fraction(self) -> float:
        return (self.byte() * 256 + self.byte()) / 65536.0

    def choice(self, seq):
        return seq[min(int(self.fraction() * len(seq)), len(seq) - 1)]


tapes = st.binary(min_size=8, max_size=40)


def build_wild_pool(n: int = 400, seed: int = 7) -> list:
    """Fixed pool of wrong-typed, out-of-range and odd values for the mutators."""
    rng = random.Random(seed)

    def scalar():
        return rng.choice([
            None, True, False, rng.choice(SPECIAL), rng.uniform(-1e6, 1e6), rng.randint(-(2**63), 2**64 - 1),
            rng.randint(-3, 70000), struct.unpack("<d", rng.getrandbits(64).to_bytes(8, "little"))[0],
            "".join(chr(rng.randint(0, 0x2FFF)) for _ in range(rng.randint(0, 20))),
            bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 10))),
            rng.choice(TYPE_NAMES + FIELD_NAMES + sorted(EVENT_KINDS) + ["a/b", "*", "x" * 300]),
        ])

    pool = list(SPECIAL)
    while len(pool) < n:
        kind = rng.random()
        if kind < 0.6:
            pool.append(scalar())
        elif kind < 0.8:
            pool.append([scalar() for _ in range(rng.randint(0, 4))])
        else:
            pool.append({rng.choice(FIELD_NAMES): scalar() for _ in range(rng.randint(0, 3))})
    return pool


WILD = build_wild_pool()


def wild(tape: Tape):
    return copy.deepcopy(tape.choice(WILD))


@st.composite
def message_shaped(draw):
    """A map with a (mostly) right header and the field names of a real message, values anything."""
    cls = draw(st.sampled_from(MESSAGE_TYPES))
    valid = msgpack.unpackb(draw(st.sampled_from(BY_TYPE[cls])))
    tape = Tape(draw(tapes))
    obj = {
        "v": tape.choice([V] * 6 + [V - 1, V + 1, True, float(V), str(V), None]),
        "type": tape.choice([cls.__name__] * 12 + TYPE_NAMES + ["", "tick"]),
    }
    for f in dataclasses.fields(cls):
        b = tape.byte()
        if b < 160:
            obj[f.name] = valid[f.name]  # keep the valid value (also when the tape runs out)
        elif b < 240:
            obj[f.name] = wild(tape)  # anything
        # else: missing
    if tape.byte() >= 230:
        obj[tape.choice(["extra", "v", "type", "", *FIELD_NAMES])] = wild(tape)
    return msgpack.packb(obj, use_bin_type=True)


@fuzz_settings(EXAMPLES["message_shaped"])
@given(message_shaped(), EXPECTED)
def test_message_shaped_maps(data, expected):
    check_payload(data, expected)


# --- mutations of valid encodings ------------------------------------------------------------------
TYPE_BYTES = [0x00, 0x7F, 0x80, 0x8F, 0x90, 0x9F, 0xA0, 0xBF, 0xC0, 0xC1, 0xC2, 0xC3, 0xC4, 0xC7, 0xCA,
              0xCB, 0xCC, 0xCF, 0xD3, 0xD4, 0xD9, 0xDB, 0xDC, 0xDD, 0xDE, 0xDF, 0xE0, 0xFF]
BYTE_OPS = ["flip", "truncate", "insert", "delete", "overwrite", "splice"]


def byte_mutate(data: bytes, tape: Tape):
    """Yield the payload after each of 1..4 mutations (each one is checked)."""
    data = bytearray(data)
    for _ in range(1 + tape.byte() % 4):
        if not data:
            break
        op = tape.choice(BYTE_OPS)
        pos = min(int(tape.fraction() * len(data)), len(data) - 1)
        arg = tape.byte()
        if op == "flip":
            data[pos] ^= 1 << (arg % 8)
        elif op == "truncate":
            del data[pos:]
        elif op == "insert":
            data[pos:pos] = bytes([tape.byte()]) * (1 + arg % 4)
        elif op == "delete":
            del data[pos : pos + 1 + arg % 8]
        elif op == "overwrite":  # msgpack type bytes that change the meaning of what follows
            data[pos] = TYPE_BYTES[arg % len(TYPE_BYTES)]
        else:  # splice a chunk of itself in somewhere else
            chunk = data[pos : pos + 1 + arg]
            where = int(tape.fraction() * (len(data) + 1))
            data[where:where] = chunk
        yield bytes(data)


@fuzz_settings(EXAMPLES["byte_mutations"])
@given(corpus_payloads, tapes, EXPECTED)
def test_byte_mutations(data, tape, expected):
    for payload in byte_mutate(data, Tape(tape)):
        check_payload(payload, expected)


def all_paths(node, prefix=()):
    """Paths (tuples of map keys / list indices) to every value inside a wire object."""
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    for k, v in items:
        yield prefix + (k,)
        yield from all_paths(v, prefix + (k,))


def containers(node, prefix=()):
    if isinstance(node, (dict, list)):
        yield prefix
        items = node.items() if isinstance(node, dict) else enumerate(node)
        for k, v in items:
            yield from containers(v, prefix + (k,))


def at(node, path):
    for p in path:
        node = node[p]
    return node


NON_FINITE = [float("nan"), -float("nan"), float("inf"), float("-inf")]
HUGE = [1e308, -1e308, 1.7976931348623157e308, 5e-324, 2**64 - 1, -(2**63), 2**53 + 1, 10**18,
        "x" * 5000, "é" * 300, b"\x00" * 5000, [0.0] * 2000, [[0.0, 0.0]] * 1200, {str(i): i for i in range(300)},
        [0.0] * 40_000]  # the last one exceeds the payload size limit
VERSIONS = [0, V - 1, V + 1, -1, 255, 2**32, 2**64 - 1, str(V), float(V), True, None, [V]]
# Field-level ops weighted up: a broken header hides everything after it.
STRUCT_OPS = ["delete", "swap", "swap", "nonfinite", "nonfinite", "huge", "extra", "grow", "numeric", "numeric",
              "version", "type"]


def msgpack_int(v: int) -> bool:
    return -(2**63) <= v <= 2**64 - 1


def structural_mutate(data: bytes, tape: Tape):
    """Yield the payload after each of 1..3 mutations (each one is checked)."""
    wire = msgpack.unpackb(data)  # a fresh copy every time
    for _ in range(1 + tape.byte() % 3):
        op = tape.choice(STRUCT_OPS)
        if op == "version":
            wire["v"] = tape.choice(VERSIONS)
        elif op == "type":
            wire["type"] = tape.choice([*TYPE_NAMES, "", "Commands", 7, None])
        elif op == "extra":
            box = at(wire, tape.choice(list(containers(wire))))
            if isinstance(box, dict):
                box[tape.choice(["extra", "v", "type", "x", "ac_id", ""])] = wild(tape)
            else:
                box.insert(int(tape.fraction() * len(box)), wild(tape))
        elif op == "grow":  # push a list past (or up to) its limit
            lists = [p for p in containers(wire) if isinstance(at(wire, p), list) and at(wire, p)]
            if lists:
                box = at(wire, tape.choice(lists))
                box.extend([copy.deepcopy(box[0]) for _ in range(tape.choice([1, 50, 101, 1001]))])
        else:
            paths = list(all_paths(wire))
            if not paths:
                continue
            path = tape.choice(paths)
            parent, key = at(wire, path[:-1]), path[-1]
            if op == "delete":
                del parent[key]
            elif op == "swap":
                parent[key] = wild(tape)
            elif op == "nonfinite":
                parent[key] = tape.choice(NON_FINITE)
            elif op == "huge":
                parent[key] = copy.deepcopy(tape.choice(HUGE))
            else:  # numeric: int <-> float <-> bool, often still valid
                v = parent[key]
                if isinstance(v, bool):
                    parent[key] = int(v)
                elif isinstance(v, int):
                    parent[key] = tape.choice([x for x in (float(v), v > 0, -v, v + 1) if not isinstance(x, int) or msgpack_int(x)])
                elif isinstance(v, float) and math.isfinite(v):
                    parent[key] = tape.choice([int(v), -v, v * 1e300, math.nextafter(v, math.inf)])
                    if isinstance(parent[key], int) and not msgpack_int(parent[key]):
                        parent[key] = v
        yield msgpack.packb(wire, use_bin_type=True)


@fuzz_settings(EXAMPLES["structural_mutations"])
@given(corpus_payloads, tapes, EXPECTED)
def test_structural_mutations(data, tape, expected):
    for payload in structural_mutate(data, Tape(tape)):
        check_payload(payload, expected)


@pytest.mark.parametrize("data", [b for b in CORPUS_BYTES if len(b) < 1500][::10])
def test_every_truncation_of_some_valid_payloads(data):
    """Exhaustive: every proper prefix of a valid encoding is rejected (msgpack is not prefix-closed)."""
    for n in range(len(data)):
        with pytest.raises(DecodeError):
            decode(data[:n])


def test_zz_fuzz_volume():
    """Runs last (file order): when the whole file ran, at least 10,000 fuzz payloads were checked."""
    # The configured example counts alone reach the 10,000 (each example checks >= 1 payload);
    # when the whole file ran, the payloads actually checked must reach it too.
    assert FUZZ_TOTAL >= 10_000
    if CHECKED["payloads"] < 5_000:
        return  # only part of the file was selected: the static check above still holds
    print(f"\nfuzz: {CHECKED['payloads']} payloads checked, {CHECKED['accepted']} accepted as valid")
    assert CHECKED["payloads"] >= 10_000
