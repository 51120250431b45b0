"""The wire messages: every message exchanged over the bus is defined here and nowhere else.

Like PX4 uORB or ROS .msg files, this module is the single definition of the wire formats. Each
message is a frozen dataclass; ``bus_schemas.codec`` encodes it as a msgpack map and validates it
on decode against the field types declared here plus the ``RULES`` range table below.

Conventions: all floats are SI (m, m/s, s, rad) in the local ENU frame: x east, y north, z up;
``sigma`` is the heading in rad counter-clockwise from +x (east); turn rates are rad/s,
positive = left (counter-clockwise). Convert aviation units at the edges (``bus_schemas.units``).

Changing a message (adding, removing, renaming or retyping a field, tightening a rule, adding a
kind) is a wire-format change: bump ``SCHEMA_VERSION``. Decoders reject every other version.

This module must not import from the ``agent`` or ``world`` packages.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Mapping

import numpy as np

from bus_schemas.vocabulary import CLOCKS, POLICIES

SCHEMA_VERSION = 7  # 2: one Percept per aircraft and tick; 3: JoinRequest / Assignment, SitlConfig / SitlStep / SitlState;
# 4: Plan.xy packed (PackedXY); 5: AgentConfig.settings (the logic's, typed: bus_schemas.logic_settings),
# AgentConfig.clock and AgentConfig.origin in fields of their own (were untyped "params");
# 6: Intent.sense and Intent.sense_since (horizontal resolution coordination, ACAS X style);
# 7: Intent.sides (PassingSide: the passing side kept against each other aircraft, for coordination)

# --- limits ------------------------------------------------------------------------------------
AC_ID_MAX = 65535  # ac_id is in 0..AC_ID_MAX
RUN_ID_PATTERN = r"[A-Za-z0-9_-]{1,64}"  # run ids; also safe to embed in key expressions
MAX_STR_LEN = 256  # characters, for every string without a tighter rule
MAX_PLAN_POINTS = 1000
MAX_WAYPOINTS = 100
MAX_QUEUED = 100
MAX_OBSERVATIONS = 1000  # neighbours in one Percept (~100 bytes each: well inside the payload limit)
MAX_SETTINGS = 64  # entries of a logic's settings (AgentConfig.settings)
MAX_SPEED = 400.0  # m/s
UNIT_TOL = 1e-6  # how far from 1 the length of a unit vector may be (PassingSide.t_hat; float rounding)
MAX_TURN_RATE = 1.0  # rad/s
MAX_ABS_XY = 1.0e7  # m: beyond this a local ENU frame is meaningless (Earth radius ~6.4e6 m)
MIN_Z, MAX_Z = -1.0e3, 1.0e5  # m
MAX_ABS_SIGMA = 1.0e6  # rad: any finite angle is allowed (receivers wrap); this bounds garbage
MAX_OBS_SPEED = 1000.0  # m/s per velocity component of an observation (noise included)
SEED_MAX = 2**64 - 1
AUTOPILOT_LOST = "autopilot_lost"  # Command.status prefix: the agent could not pass it to its autopilot
DECISION_FAILED = "decision_failed: "  # Command.status prefix: the logic raised; the world flies the fallback
SEQ_MAX = 2**63 - 1
EPOCH_MAX = 2**63 - 1  # a run epoch is drawn in 1..EPOCH_MAX (world.session); 0 in-process
SESSION_PATTERN = r"[A-Za-z0-9_-]{1,32}"  # an agent process's random session id; also safe in key expressions

RUN_CONTROL_KINDS = frozenset({"start", "stop", "abort"})
ACK_PREFIX = "configured: logic "  # an agent's acknowledgement of its config: Event(agent_joined, ack_detail(...))


def ack_detail(logic: str, session: str) -> str:
    """The detail of an agent's acknowledgement: the logic it flies and its session."""
    return f"{ACK_PREFIX}{logic}; session {session}"


def parse_ack(detail: str) -> tuple[str, str] | None:
    """(logic, session) of an acknowledgement's detail, else None."""
    if not detail.startswith(ACK_PREFIX):
        return None
    logic, sep, session = detail[len(ACK_PREFIX):].partition("; session ")
    return (logic, session) if sep and logic else None

EVENT_KINDS = frozenset(
    {
        "agent_joined",
        "agent_left",
        "command_missed",
        "decode_error",
        "run_started",
        "run_finished",
        "run_aborted",
        "loss_of_separation",
        "nmac",
        "autopilot_lost",  # an agent's MAVLink autopilot stopped answering (agent.autopilot)
        "agent_refused",  # the world refuses a second agent for an aircraft (detail: its session)
        "agent_gave_up",  # a second agent that never got a config, giving up (detail: its session)
        "agent_building",  # an agent builds its logic (the world waits for it, up to its build bound)
        "agent_stopped",  # an agent acknowledges the final stop (the world stops repeating it)
        "config_conflict",  # an agent was sent a different config within its run, and refused it
        "decision_failed",  # an agent's logic raised: the aircraft flew its fallback (the run is degraded)
        "autopilot_back",
        "info",
        "warning",
        "error",
    }
)


# --- messages ----------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Waypoint:
    """A waypoint: position (m) and heading sigma (rad)."""

    x: float
    y: float
    sigma: float


class PackedXY:
    """Field type of a plan's positions: n points (x, y), m. On the wire one msgpack bin of n * 16
    bytes, x0 y0 x1 y1 ... as little-endian IEEE 754 float64 (wire format 4; before, an array of n
    [x, y] arrays). Decoded to a read-only numpy array of shape (n, 2); encoded from such an array
    or from a list of (x, y) pairs. Why: a 121-point plan took ~200 us to check and ~200 us to
    build as 242 msgpack floats, on every intent an aircraft sends and each neighbour receives;
    packed, a few microseconds, with the same checks (point count, finite, within range)."""


@dataclass(frozen=True, slots=True, eq=False)
class Plan:
    """Planned positions (m) at t0, t0+dt, t0+2dt, ... (s); at most MAX_PLAN_POINTS points."""

    t0: float
    dt: float
    xy: PackedXY  # (n, 2): a read-only float64 array when decoded

    def __eq__(self, other: object) -> bool:  # xy is an array: compared by value, not element-wise
        if not isinstance(other, Plan):
            return NotImplemented
        if self.t0 != other.t0 or self.dt != other.dt:
            return False
        a, b = self.xy, other.xy
        if a is b:
            return True
        try:
            return bool(np.array_equal(np.asarray(a, dtype=float), np.asarray(b, dtype=float)))
        except (TypeError, ValueError):  # a malformed xy (never decoded): equal only to itself
            return False


@dataclass(frozen=True, slots=True)
class AircraftState:
    """The true state the world reports to the aircraft itself; turn_rate is the command in effect."""

    run: str
    ac_id: int
    t: float
    x: float
    y: float
    z: float
    sigma: float
    speed: float
    turn_rate: float


@dataclass(frozen=True, slots=True)
class Observation:
    """What ``observer`` perceives of ``target`` at time t (noise already applied by the world)."""

    run: str
    observer: int
    target: int
    t: float
    x: float
    y: float
    z: float
    vx: float
    vy: float


@dataclass(frozen=True, slots=True)
class Percept:
    """Everything aircraft ``ac_id`` is told at tick t, in one message: its own true state and its
    observations of the neighbours (one per neighbour the world reports, noise applied).

    One message per aircraft and tick, not one per (observer, target) pair: with N aircraft the
    world publishes N messages a tick instead of N², and the agent wakes once.
    """

    run: str
    ac_id: int
    t: float
    state: AircraftState
    observations: list[Observation]
    epoch: int = 0  # the world's start that sent it (AgentConfig.epoch); 0 in-process
    # the agent process the world takes this aircraft's commands from ("" before one acknowledged, and
    # in-process): a second agent for the aircraft sees it is not that one and never decides
    session: str = ""


@dataclass(frozen=True, slots=True)
class PassingSide:
    """The passing side an aircraft keeps against ``other``: the half-plane ``orientation`` x the
    left normal of the relative track ``t_hat`` (unit, own minus other, as chosen) that the own
    position relative to the other's must stay in at their closest approach, chosen at ``since``.
    The other aircraft of an equipped pair takes the same half-plane, seen from its side: the
    orientation with the track reversed (agent.mpc_logic, coordinated sides)."""

    other: int
    orientation: int
    t_hat_x: float
    t_hat_y: float
    since: float


@dataclass(frozen=True, slots=True)
class Intent:
    """The aircraft's published intent: its route, the next waypoint index, plan and queued commands.

    ``next_wp`` indexes ``route``; ``next_wp == len(route)`` means the route is complete.
    ``queued_turn_rates`` are commands already issued but not yet in effect (response delay).
    ``sense`` is the horizontal sense of the resolution the aircraft is flying (+1 left, -1 right,
    0 none) and ``sense_since`` the time it took it: what a coordinating logic reads to take the
    complementary sense (ACAS X coordination; agent.acasxu.logic). ``sides``: the passing sides it
    keeps, one per other aircraft at most (``PassingSide``; the MPC's).
    """

    run: str
    ac_id: int
    t: float
    speed: float
    route: list[Waypoint]
    next_wp: int
    plan: Plan | None
    queued_turn_rates: list[float]
    epoch: int = 0  # the run (AgentConfig.epoch) its agent was configured for
    session: str = ""  # its agent process (Command.session): a refused second agent's intents are dropped
    sense: int = 0
    sense_since: float = 0.0
    sides: list[PassingSide] = field(default_factory=list)


@dataclass(frozen=True, slots=True)
class Command:
    """The command an agent issues at tick t: turn rate (rad/s, positive = left)."""

    run: str
    ac_id: int
    t: float
    turn_rate: float
    solve_time_s: float
    status: str
    session: str = ""  # the issuing agent process (random per process; "" in-process): one agent per aircraft


@dataclass(frozen=True, slots=True)
class Tick:
    """The clock: simulation time t (s) and a sequence number."""

    run: str
    t: float
    seq: int


@dataclass(frozen=True, slots=True)
class ClockSettings:
    """The clock of a distributed run, for its agents (world/session.py): ``clock`` is one of
    ``vocabulary.CLOCKS``; in lock-step an agent waits up to ``intent_wait_s`` for its neighbours'
    intents of the tick before (agent/session.py)."""

    clock: str
    intent_wait_s: float


@dataclass(frozen=True, slots=True)
class GeoOrigin:
    """The geodetic point (WGS-84) of the run's local ENU frame: what an autopilot adapter needs to
    turn its aircraft's latitude and longitude into the run's x, y."""

    lat_deg: float
    lon_deg: float
    alt_m: float


@dataclass(frozen=True, slots=True)
class AgentConfig:
    """What the world tells an agent at the start of a run.

    ``logic`` names a registered logic (``bus_schemas.logics``); ``settings`` are its settings,
    defaults resolved (``LogicSettings.as_wire``), checked on decode by the logic's own model when
    this process knows the logic. ``clock`` is set in a distributed run only; ``origin`` only for an
    aircraft flown on an autopilot."""

    run: str
    ac_id: int
    speed: float
    z: float
    initial: Waypoint
    route: list[Waypoint]
    equipped: bool
    logic: str
    policy: str
    nominal_delay_s: float
    max_turn_rate: float
    settings: dict[str, float | int | str | bool]
    clock: ClockSettings | None = None
    origin: GeoOrigin | None = None
    # Drawn by each start of a world (0 in-process): an agent that sees a new one starts afresh, and
    # takes percepts and a stop of its own epoch only, so two runs are never mixed.
    epoch: int = 0


@dataclass(frozen=True, slots=True)
class RunControl:
    """Run control from the world: kind is one of RUN_CONTROL_KINDS."""

    run: str
    kind: str
    t_end: float
    dt: float
    seed: int
    epoch: int = 0  # the world's start that sends it (AgentConfig.epoch)


@dataclass(frozen=True, slots=True)
class Event:
    """Something worth logging: kind is one of EVENT_KINDS; ac_id is None for run-wide events."""

    run: str
    t: float
    kind: str
    ac_id: int | None
    detail: str


@dataclass(frozen=True, slots=True)
class JoinRequest:
    """An agent started without an id (``daa-agent --id auto``) asks the world for an aircraft;
    ``session`` is the agent process's random id, which the answer is addressed to."""

    run: str
    session: str


@dataclass(frozen=True, slots=True)
class Assignment:
    """The world's answer to a JoinRequest: the aircraft ``ac_id`` the session is to fly, or None
    when every aircraft already has an agent (``detail`` says why)."""

    run: str
    session: str
    ac_id: int | None
    detail: str


@dataclass(frozen=True, slots=True)
class SitlConfig:
    """The world to aircraft ``ac_id``'s ``daa-sitl`` process: where its vehicle starts (ENU at the
    origin, SI), the frame's geodetic origin, the response delay between its autopilot's accepted
    guidance and its effect (s), and the JSBSim model."""

    run: str
    ac_id: int
    x: float
    y: float
    z: float
    sigma: float
    speed: float
    origin_lat_deg: float
    origin_lon_deg: float
    origin_alt_m: float
    delay_s: float
    model: str


@dataclass(frozen=True, slots=True)
class SitlStep:
    """The world's clock for a ``daa-sitl`` process: fly from t to t + dt, once the autopilot has
    accepted ``expected_guidance`` guidance commands in all (those of every tick its agent commanded)."""

    run: str
    ac_id: int
    t: float
    dt: float
    expected_guidance: int


@dataclass(frozen=True, slots=True)
class SitlState:
    """A ``daa-sitl`` process's truth of its aircraft at t (ENU at the origin, SI; sigma the course),
    for the world only, with its autopilot's counts so far."""

    run: str
    ac_id: int
    t: float
    x: float
    y: float
    z: float
    sigma: float
    speed: float
    guidance_received: int
    guidance_missed: int
    acks: int


MESSAGE_TYPES: tuple[type, ...] = (
    Waypoint,
    PassingSide,
    Plan,
    AircraftState,
    Observation,
    Percept,
    Intent,
    Command,
    Tick,
    ClockSettings,
    GeoOrigin,
    AgentConfig,
    RunControl,
    Event,
    JoinRequest,
    Assignment,
    SitlConfig,
    SitlStep,
    SitlState,
)


# --- validation rules --------------------------------------------------------------------------
@dataclass(frozen=True)
class Rule:
    """A constraint on one field (or on the elements of a list field, key suffixed with "[]").

    Numbers: lo/hi bounds, open or closed (floats must also be finite, always).
    Strings, lists and maps: min_len/max_len (characters or elements). Strings: a full-match
    regex ``pattern`` and/or a set of allowed ``choices``.
    """

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    min_len: int = 0
    max_len: int | None = None
    pattern: str | None = None
    choices: frozenset[str] | None = None


_TIME = Rule(lo=0.0)
_AC_ID = Rule(lo=0, hi=AC_ID_MAX)
_SPEED = Rule(lo=0.0, lo_open=True, hi=MAX_SPEED)
_TURN_RATE = Rule(lo=-MAX_TURN_RATE, hi=MAX_TURN_RATE)
_XY = Rule(lo=-MAX_ABS_XY, hi=MAX_ABS_XY)
_STEP = Rule(lo=0.0, lo_open=True)

# Looked up as "Class.field" first, then "field"; element rules add "[]" per list/tuple level,
# map keys use ".key". Strings without a rule get max_len=MAX_STR_LEN; every list and map must
# have a max_len here (the codec refuses to build a spec otherwise). Floats are always finite.
RULES: Mapping[str, Rule] = {
    "run": Rule(pattern=RUN_ID_PATTERN),
    "ac_id": _AC_ID,
    "observer": _AC_ID,
    "target": _AC_ID,
    "t": _TIME,
    "t0": _TIME,
    "dt": _STEP,
    "x": _XY,
    "y": _XY,
    "z": Rule(lo=MIN_Z, hi=MAX_Z),
    "sigma": Rule(lo=-MAX_ABS_SIGMA, hi=MAX_ABS_SIGMA),
    "speed": _SPEED,
    "vx": Rule(lo=-MAX_OBS_SPEED, hi=MAX_OBS_SPEED),
    "vy": Rule(lo=-MAX_OBS_SPEED, hi=MAX_OBS_SPEED),
    "turn_rate": _TURN_RATE,
    "Plan.xy": Rule(min_len=1, max_len=MAX_PLAN_POINTS),
    "Plan.xy[][]": _XY,
    "Percept.observations": Rule(max_len=MAX_OBSERVATIONS),
    "route": Rule(max_len=MAX_WAYPOINTS),
    "Intent.next_wp": Rule(lo=0, hi=MAX_WAYPOINTS),
    "Intent.queued_turn_rates": Rule(max_len=MAX_QUEUED),
    "Intent.queued_turn_rates[]": _TURN_RATE,
    "Intent.sense": Rule(lo=-1, hi=1),
    "Intent.sense_since": _TIME,
    "Intent.sides": Rule(max_len=MAX_OBSERVATIONS),
    "PassingSide.other": _AC_ID,
    "PassingSide.orientation": Rule(lo=-1, hi=1),
    "PassingSide.t_hat_x": Rule(lo=-1.0, hi=1.0),
    "PassingSide.t_hat_y": Rule(lo=-1.0, hi=1.0),
    "PassingSide.since": _TIME,
    "Command.solve_time_s": Rule(lo=0.0),
    "Command.status": Rule(max_len=MAX_STR_LEN),
    "Command.session": Rule(pattern=r"[A-Za-z0-9_-]{0,32}"),
    "Tick.seq": Rule(lo=0, hi=SEQ_MAX),
    "epoch": Rule(lo=0, hi=EPOCH_MAX),
    "Intent.session": Rule(pattern=r"[A-Za-z0-9_-]{0,32}"),
    "Percept.session": Rule(pattern=r"[A-Za-z0-9_-]{0,32}"),
    "AgentConfig.logic": Rule(pattern=r"[a-z][a-z0-9_-]{0,31}"),  # bus_schemas.logics.LOGIC_NAME_PATTERN
    "AgentConfig.policy": Rule(choices=frozenset(POLICIES)),
    "AgentConfig.nominal_delay_s": Rule(lo=0.0),
    "AgentConfig.max_turn_rate": Rule(lo=0.0, lo_open=True, hi=MAX_TURN_RATE),
    "AgentConfig.settings": Rule(max_len=MAX_SETTINGS),
    "AgentConfig.settings.key": Rule(pattern=r"[A-Za-z_][A-Za-z0-9_]{0,63}"),
    "AgentConfig.settings[]": Rule(max_len=MAX_STR_LEN),
    "ClockSettings.clock": Rule(choices=frozenset(CLOCKS)),
    "ClockSettings.intent_wait_s": Rule(lo=0.0, lo_open=True, hi=3600.0),
    "GeoOrigin.lat_deg": Rule(lo=-89.0, hi=89.0),  # as the scenario's origin (world.scenario)
    "GeoOrigin.lon_deg": Rule(lo=-180.0, hi=180.0),
    "GeoOrigin.alt_m": Rule(lo=-1000.0, hi=20000.0),
    "RunControl.kind": Rule(choices=RUN_CONTROL_KINDS),
    "RunControl.t_end": Rule(lo=0.0),
    "RunControl.seed": Rule(lo=0, hi=SEED_MAX),
    "Event.kind": Rule(choices=EVENT_KINDS),
    "Event.detail": Rule(max_len=MAX_STR_LEN),
    "JoinRequest.session": Rule(pattern=SESSION_PATTERN),
    "Assignment.session": Rule(pattern=SESSION_PATTERN),
    "Assignment.detail": Rule(max_len=MAX_STR_LEN),
    "SitlConfig.origin_lat_deg": Rule(lo=-89.0, hi=89.0),  # as the scenario's origin (world.scenario)
    "SitlConfig.origin_lon_deg": Rule(lo=-180.0, hi=180.0),
    "SitlConfig.origin_alt_m": Rule(lo=-1000.0, hi=20000.0),
    "SitlConfig.delay_s": Rule(lo=0.0),
    "SitlConfig.model": Rule(pattern=r"[A-Za-z0-9_.-]{1,64}"),
    "SitlStep.expected_guidance": Rule(lo=0, hi=SEQ_MAX),
    "SitlState.guidance_received": Rule(lo=0, hi=SEQ_MAX),
    "SitlState.guidance_missed": Rule(lo=0, hi=SEQ_MAX),
    "SitlState.acks": Rule(lo=0, hi=SEQ_MAX),
}

# Cross-field checks, run after every field has passed: (field named in the reason, problem,
# predicate over the decoded field values).
def _settings_valid(f: Mapping[str, object]) -> bool:
    """The settings pass their logic's own model, when this process knows the logic (an unknown
    one is refused, named, by the agent that is asked to build it: agent.logic.build_logic)."""
    from bus_schemas.logics import LogicError, validate_settings

    try:
        validate_settings(f["logic"], f["settings"])
    except LogicError as err:
        return "unknown logic" in str(err) or "cannot be loaded" in str(err)
    return True


CHECKS: Mapping[str, tuple[tuple[str, str, Callable[[Mapping[str, object]], bool]], ...]] = {
    "AgentConfig": (
        ("settings", "not valid for its logic (bus_schemas.logic_settings)", _settings_valid),
    ),
    "Intent": (
        ("next_wp", "beyond end of route", lambda f: f["next_wp"] <= len(f["route"])),
        ("sides", "one against itself, or two against one aircraft",
         lambda f: len({p.other for p in f["sides"]} | {f["ac_id"]}) == len(f["sides"]) + 1),
        ("sides", "chosen after the intent's time", lambda f: all(p.since <= f["t"] for p in f["sides"])),
    ),
    "PassingSide": (
        ("orientation", "neither side (0)", lambda f: f["orientation"] != 0),
        ("t_hat_x", "relative track not a unit vector",
         lambda f: abs(math.hypot(f["t_hat_x"], f["t_hat_y"]) - 1.0) <= UNIT_TOL),
    ),
    "Percept": (
        ("state", "not this aircraft's or not at t",
         lambda f: f["state"].ac_id == f["ac_id"] and f["state"].t == f["t"] and f["state"].run == f["run"]),
        ("observations", "not this aircraft's or not at t",
         lambda f: all(o.observer == f["ac_id"] and o.t == f["t"] and o.run == f["run"] for o in f["observations"])),
        ("observations", "a target twice", lambda f: len({o.target for o in f["observations"]}) == len(f["observations"])),
    ),
    "Observation": (
        ("target", "equals observer", lambda f: f["target"] != f["observer"]),
    ),
}
