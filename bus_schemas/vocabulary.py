"""The project's vocabulary: every choice a scenario, a command line, a wire message or a table
names, and the limits they share, each written once.

Each choice is a ``Literal`` type (what pydantic and the type checker see) and the tuple of its
values (what a command line lists and checks). The scenario format (``world.scenario``), the wire
format (``bus_schemas.messages``), the command lines (``daa``, ``daa-world``, ``daa-agent``) and the
tables (``daa.table``) import them from here; ``tests/test_vocabulary.py`` checks that no other
module spells them out again.

Logic names are not listed here: logics are registered (``bus_schemas.logics``), so a third-party
package adds its own.

This module must not import from the ``agent`` or ``world`` packages.
"""
from __future__ import annotations

import math
from typing import Literal, get_args

# -- choices ------------------------------------------------------------------------------------
# Delay policies (paper §III-B): what the logic issues given the commands already on their way.
Policy = Literal["common", "delay", "predict"]
POLICIES: tuple[str, ...] = get_args(Policy)

# Who runs a DAA logic in a paper encounter (paper §IV): partial = AC2 only; all = both.
Equipage = Literal["partial", "all"]
EQUIPAGES: tuple[str, ...] = get_args(Equipage)

# Named response delays (paper §IV: auto 1 s, quick 4 s, slow 12 s; stoch lognormal): world.delays.
DelayName = Literal["auto", "quick", "slow", "stoch"]
DELAY_NAMES: tuple[str, ...] = get_args(DelayName)

# How an aircraft's truth is advanced: the paper's unicycle (§II-A), or daa-sitl (JSBSim behind MAVLink).
Dynamics = Literal["unicycle", "sitl"]
DYNAMICS: tuple[str, ...] = get_args(Dynamics)
SITL: Literal["sitl"] = "sitl"  # a scenario aircraft's ``dynamics`` value for daa-sitl (None: the unicycle)

# The MPC's solvers: the fast SQP path (agent/sqp.py; sided variant only) and IPOPT (agent/mpc.py).
Solver = Literal["sqp", "ipopt"]
SOLVERS: tuple[str, ...] = get_args(Solver)

# The MPC's variants: ``sided`` (ours: passing sides, plan exchange) and ``paper`` (eq. (2) as printed).
Variant = Literal["sided", "paper"]
VARIANTS: tuple[str, ...] = get_args(Variant)

# The MPC's reference: ``route`` (the flight plan in time; ours) or ``intent`` (Dubins from now; the paper's).
# What the MPC's plan minimises: eq. (2)'s tracking error, or the additional flight distance (agent.mpc)
Cost = Literal["track", "afd"]
COSTS: tuple[str, ...] = get_args(Cost)
Reference = Literal["route", "intent"]
REFERENCES: tuple[str, ...] = get_args(Reference)
# The response delay the MPC plans with: the nominal one it is told (the mean of a lognormal: paper
# §III-B), or the one its own flight shows (agent.dead_time; ours).
DelayEstimate = Literal["nominal", "observed"]
DELAY_ESTIMATES: tuple[str, ...] = get_args(DelayEstimate)

# ACAS Xu's combination of several intruders' scores (agent/acasxu/logic.py, step 3).
MultiThreat = Literal["sum", "worst"]
MULTI_THREAT_MODES: tuple[str, ...] = get_args(MultiThreat)
# How ACAS Xu returns to its route after clear of conflict (agent/acasxu/logic.py).
Resume = Literal["direct", "clear"]
RESUME_RULES: tuple[str, ...] = get_args(Resume)

# A distributed run's clock (world/session.py): deterministic lock-step, or wall-clock real time.
Clock = Literal["lockstep", "realtime"]
CLOCKS: tuple[str, ...] = get_args(Clock)

# Zenoh modes of daa-world and where a SITL aircraft is flown in a distributed run.
ZenohMode = Literal["router", "peer"]
ZENOH_MODES: tuple[str, ...] = get_args(ZenohMode)
SitlHosting = Literal["hosted", "process"]
SITL_HOSTINGS: tuple[str, ...] = get_args(SitlHosting)

# The logic of an aircraft without DAA: it flies its route, blind (agent.core.RouteFollower).
NO_LOGIC = "none"

# -- limits -------------------------------------------------------------------------------------
MAX_TURN_RATE_DEG = 2.0  # deg/s: every aircraft's and both logics' turn-rate limit (paper §IV)
MAX_TURN_RATE_RAD = math.radians(MAX_TURN_RATE_DEG)
PAPER_HORIZON = 120  # steps of 1 s: the paper's N (§IV), the paper variant's horizon
# steps of 1 s: the sided variant's (ours): the whole conflict and the way back from the first tick of
# a paper encounter, its closest approach 300 s ahead (bus_schemas.logic_settings, docs/mpc.md)
SIDED_HORIZON = 300
MIN_HORIZON = 10  # steps: shorter cannot see a conflict before it is too late to turn (ours)
MAX_HORIZON = 600  # steps: 10 min of look-ahead, the whole of a paper encounter (ours)


def one_of(option: str, value, allowed: tuple[str, ...]) -> str:
    """``value`` if it is one of ``allowed``, else a ValueError that names the option and the choices."""
    if value not in allowed:
        raise ValueError(f"{option} must be one of {', '.join(allowed)}, got {value!r}")
    return value


def delay_value(text: str, option: str = "--delay"):
    """A delay given as text: one of ``DELAY_NAMES``, or seconds (finite, >= 0) as a float."""
    if text in DELAY_NAMES:
        return text
    try:
        v = float(text)
    except (TypeError, ValueError):
        raise ValueError(f"{option} must be {', '.join(DELAY_NAMES)} or seconds, got {text!r}") from None
    if not (v >= 0.0) or not math.isfinite(v):
        raise ValueError(f"{option} in seconds must be finite and >= 0, got {text!r}")
    return v
