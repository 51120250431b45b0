"""Issue 12's question: would msgspec (typed msgpack structs, validated on decode) decode our
messages faster than the codec's compiled fast path, with the same checks?

The two heaviest messages an agent decodes every tick are measured on the same bytes (what
``bus_schemas.codec.encode`` sends): a neighbour's ``Intent`` with a 121-point plan, and a
``Percept`` with 9 observations (10 aircraft). The msgspec side declares the same ranges with
``msgspec.Meta`` and runs the same cross-field checks in ``__post_init__``; it also has to turn
its structs into our message dataclasses, which the agents use (both columns are given). It first
checks that it rejects what the codec rejects on a few corrupt payloads (NaN, out of range,
wrong type, missing field, cross-field), since a faster decoder that accepts more is no answer.
Interleaved repetitions, medians, ratios; written to ``benchmarks/results/codec_msgspec.json``.

    pip install -e '.[bench]' && python benchmarks/bench_codec_msgspec.py [--reps 7] [--n 2000]
"""
from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path
from typing import Annotated, Optional

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import msgpack  # noqa: E402
import numpy as np  # noqa: E402

from bus_schemas import codec  # noqa: E402
from bus_schemas import messages as m  # noqa: E402

try:
    import msgspec
    from msgspec import Meta, Struct
except ImportError:  # named, not a traceback: it is not one of the project's dependencies
    sys.exit("error: this benchmark needs msgspec: pip install msgspec")

# the same ranges as bus_schemas.messages.RULES (floats must be finite: msgspec's bounds reject NaN,
# and the finite bounds reject inf)
AcId = Annotated[int, Meta(ge=0, le=m.AC_ID_MAX)]
Time = Annotated[float, Meta(ge=0.0, le=1e300)]
XY = Annotated[float, Meta(ge=-m.MAX_ABS_XY, le=m.MAX_ABS_XY)]
Z = Annotated[float, Meta(ge=m.MIN_Z, le=m.MAX_Z)]
Sigma = Annotated[float, Meta(ge=-m.MAX_ABS_SIGMA, le=m.MAX_ABS_SIGMA)]
Speed = Annotated[float, Meta(gt=0.0, le=m.MAX_SPEED)]
ObsV = Annotated[float, Meta(ge=-m.MAX_OBS_SPEED, le=m.MAX_OBS_SPEED)]
Rate = Annotated[float, Meta(ge=-m.MAX_TURN_RATE, le=m.MAX_TURN_RATE)]
Step = Annotated[float, Meta(gt=0.0, le=1e300)]
Run = Annotated[str, Meta(pattern=f"^{m.RUN_ID_PATTERN}$")]


class SWaypoint(Struct, forbid_unknown_fields=True):
    x: XY
    y: XY
    sigma: Sigma


class SPlan(Struct, forbid_unknown_fields=True):
    t0: Time
    dt: Step
    xy: Annotated[bytes, Meta(min_length=16, max_length=16 * m.MAX_PLAN_POINTS)]  # packed (wire format 4)

    def __post_init__(self):
        if len(self.xy) % 16:
            raise ValueError("Plan.xy: not whole points")
        a = np.frombuffer(self.xy, dtype="<f8")
        if not (-m.MAX_ABS_XY <= a.min() and a.max() <= m.MAX_ABS_XY):  # NaN fails both
            raise ValueError("Plan.xy: not finite or out of range")


class SIntent(Struct, forbid_unknown_fields=True):
    v: int
    type: str
    run: Run
    ac_id: AcId
    t: Time
    speed: Speed
    route: Annotated[list[SWaypoint], Meta(max_length=m.MAX_WAYPOINTS)]
    next_wp: Annotated[int, Meta(ge=0, le=m.MAX_WAYPOINTS)]
    plan: Optional[SPlan]
    queued_turn_rates: Annotated[list[Rate], Meta(max_length=m.MAX_QUEUED)]

    def __post_init__(self):
        if self.v != m.SCHEMA_VERSION or self.type != "Intent":
            raise ValueError("Intent: wrong version or type")
        if self.next_wp > len(self.route):
            raise ValueError("Intent.next_wp: beyond end of route")


class SState(Struct, forbid_unknown_fields=True):
    run: Run
    ac_id: AcId
    t: Time
    x: XY
    y: XY
    z: Z
    sigma: Sigma
    speed: Speed
    turn_rate: Rate


class SObservation(Struct, forbid_unknown_fields=True):
    run: Run
    observer: AcId
    target: AcId
    t: Time
    x: XY
    y: XY
    z: Z
    vx: ObsV
    vy: ObsV

    def __post_init__(self):
        if self.target == self.observer:
            raise ValueError("Observation.target: equals observer")


class SPercept(Struct, forbid_unknown_fields=True):
    v: int
    type: str
    run: Run
    ac_id: AcId
    t: Time
    state: SState
    observations: Annotated[list[SObservation], Meta(max_length=m.MAX_OBSERVATIONS)]

    def __post_init__(self):
        if self.v != m.SCHEMA_VERSION or self.type != "Percept":
            raise ValueError("Percept: wrong version or type")
        s = self.state
        if s.ac_id != self.ac_id or s.t != self.t or s.run != self.run:
            raise ValueError("Percept.state: not this aircraft's or not at t")
        if any(o.observer != self.ac_id or o.t != self.t or o.run != self.run for o in self.observations):
            raise ValueError("Percept.observations: not this aircraft's or not at t")
        if len({o.target for o in self.observations}) != len(self.observations):
            raise ValueError("Percept.observations: a target twice")


def _to_intent(s: SIntent) -> m.Intent:
    plan = None if s.plan is None else m.Plan(s.plan.t0, s.plan.dt,
                                              np.frombuffer(s.plan.xy, dtype="<f8").reshape(-1, 2))
    return m.Intent(s.run, s.ac_id, s.t, s.speed, [m.Waypoint(w.x, w.y, w.sigma) for w in s.route], s.next_wp,
                    plan, s.queued_turn_rates)


def _to_percept(s: SPercept) -> m.Percept:
    st = s.state
    return m.Percept(s.run, s.ac_id, s.t, m.AircraftState(st.run, st.ac_id, st.t, st.x, st.y, st.z, st.sigma,
                                                          st.speed, st.turn_rate),
                     [m.Observation(o.run, o.observer, o.target, o.t, o.x, o.y, o.z, o.vx, o.vy)
                      for o in s.observations])


def samples() -> tuple[m.Intent, m.Percept]:
    plan = m.Plan(120.0, 1.0, [(100.0 + 61.7 * k, -9000.0 + 3.1 * k * k / 100) for k in range(121)])
    intent = m.Intent("dist", 3, 120.0, 61.73, [m.Waypoint(18000.0, 9000.0, 0.5)], 0, plan, [0.01] * 12)
    state = m.AircraftState("dist", 3, 120.0, 1500.0, -200.0, 2438.4, 1.2, 61.73, 0.0)
    obs = [m.Observation("dist", 3, j, 120.0, 100.0 * j, -50.0 * j, 2438.4, 60.0, -5.0) for j in range(1, 11) if j != 3]
    return intent, m.Percept("dist", 3, 120.0, state, obs)


def corrupt(payload: bytes, path: tuple, value) -> bytes:
    d = msgpack.unpackb(payload, raw=False, strict_map_key=False)
    node = d
    for k in path[:-1]:
        node = node[k]
    if value is KeyError:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return msgpack.packb(d, use_bin_type=True)


def agree_on_rejections(intent_b: bytes, percept_b: bytes, dec_i, dec_p) -> list[dict]:
    xy = np.frombuffer(msgpack.unpackb(intent_b, raw=False)["plan"]["xy"], dtype="<f8").copy()
    xy[10] = math.inf  # point 5's x
    cases = [("intent", ("speed",), math.nan), ("intent", ("plan", "xy"), xy.tobytes()),
             ("intent", ("queued_turn_rates", 0), 2.0), ("intent", ("next_wp",), 5),
             ("intent", ("run",), "bad id!"), ("intent", ("route",), KeyError),
             ("percept", ("state", "ac_id"), 4), ("percept", ("observations", 1, "target"), 1),
             ("percept", ("observations", 0, "target"), 3), ("percept", ("state", "z"), "high")]
    out = []
    # a key twice (msgspec keeps the last value, the codec refuses the map): built by hand, since
    # msgpack.packb cannot write a map with a duplicate key
    d = msgpack.unpackb(intent_b, raw=False)
    body = b"".join(msgpack.packb(k) + msgpack.packb(v) for k, v in d.items())
    dup = bytes([0x80 | (len(d) + 1)]) + body + msgpack.packb("speed") + msgpack.packb(70.0)
    extra = [("intent", ("speed",), "given twice", dup)]
    for which, path, value, *given in [c + (None,) for c in cases] + extra:
        raw = given[0] if given and given[0] is not None else corrupt(intent_b if which == "intent" else percept_b,
                                                                        path, value)
        ours = theirs = True
        try:
            codec.decode(raw)
        except codec.DecodeError:
            ours = False
        try:
            (dec_i if which == "intent" else dec_p)(raw)
        except (msgspec.ValidationError, msgspec.DecodeError, ValueError):
            theirs = False
        shown = f"<{len(value)} packed bytes, an inf>" if isinstance(value, bytes) else repr(value)
        out.append({"case": f"{which}.{'.'.join(map(str, path))} = {shown}", "codec_accepts": ours,
                    "msgspec_accepts": theirs})
    return out


def per_call_us(fn, payload: bytes, n: int) -> float:
    t0 = time.perf_counter()
    for _ in range(n):
        fn(payload)
    return (time.perf_counter() - t0) / n * 1e6


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--reps", type=int, default=7)
    ap.add_argument("--n", type=int, default=2000)
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/codec_msgspec.json"))
    a = ap.parse_args()
    intent, percept = samples()
    ib, pb = codec.encode(intent), codec.encode(percept)
    di, dp = msgspec.msgpack.Decoder(SIntent), msgspec.msgpack.Decoder(SPercept)
    assert _to_intent(di.decode(ib)) == codec.decode(ib) and _to_percept(dp.decode(pb)) == codec.decode(pb)
    rejections = agree_on_rejections(ib, pb, di.decode, dp.decode)
    fns = {"codec": codec.decode,
           "msgspec_structs": None, "msgspec_to_messages": None}
    res = {}
    for name, payload, dec, conv in (("Intent", ib, di, _to_intent), ("Percept", pb, dp, _to_percept)):
        cols = {"codec": codec.decode, "msgspec_structs": dec.decode,
                "msgspec_to_messages": (lambda b, d=dec, c=conv: c(d.decode(b)))}
        times = {k: [] for k in cols}
        for _ in range(a.reps):
            for k, fn in cols.items():  # interleaved: the machine's noise falls on all three alike
                times[k].append(per_call_us(fn, payload, a.n))
        med = {k: statistics.median(v) for k, v in times.items()}
        res[name] = {"bytes": len(payload), "median_us": {k: round(v, 2) for k, v in med.items()},
                     "codec_over_msgspec_structs": round(med["codec"] / med["msgspec_structs"], 2),
                     "codec_over_msgspec_to_messages": round(med["codec"] / med["msgspec_to_messages"], 2)}
        print(f"{name:8s} {len(payload):5d} B  codec {med['codec']:7.1f} us  msgspec {med['msgspec_structs']:6.1f} us "
              f"(+ to our messages {med['msgspec_to_messages']:6.1f} us)  ratio {res[name]['codec_over_msgspec_structs']}"
              f" / {res[name]['codec_over_msgspec_to_messages']}")
    bad = [r for r in rejections if r["codec_accepts"] != r["msgspec_accepts"]]
    for r in rejections:
        print(f"  {r['case']:45s} codec {'accepts' if r['codec_accepts'] else 'rejects'}, "
              f"msgspec {'accepts' if r['msgspec_accepts'] else 'rejects'}")
    doc = {"date": time.strftime("%Y-%m-%d"), "msgspec": msgspec.__version__, "reps": a.reps, "n": a.n,
           "results": res, "rejections": rejections, "verdicts_differ": len(bad)}
    from results_store import record

    record(a.out, doc, "the project's codec against msgspec: encode/decode times and what each rejects")
    print(f"-> {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
