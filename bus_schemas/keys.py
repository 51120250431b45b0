"""Key expressions: where each message lives on the bus. One function per key.

Layout (``run`` matches messages.RUN_ID_PATTERN, ``ac`` is an ac_id 0..65535)::

    daa/{run}/ac/{ac}/percept   Percept         world -> aircraft ac (its true state and what it
                                                perceives of the others, once a tick)
    daa/{run}/ac/{ac}/intent    Intent          aircraft ac -> everyone
    daa/{run}/ac/{ac}/cmd       Command         aircraft ac -> world
    daa/{run}/ac/{ac}/config    AgentConfig     world -> aircraft ac
    daa/{run}/ac/{ac}/events    Event           aircraft ac's agent -> world (its acknowledgement, its
                                                building, a give-up, its autopilot; bound to ac by the key)
    daa/{run}/ac/{ac}/alive     (liveliness token of aircraft ac's agent)
    daa/{run}/world/alive       (liveliness token of the world hosting the run)
    daa/{run}/tick              Tick            world -> everyone
    daa/{run}/control           RunControl      world -> everyone
    daa/{run}/events            Event           world -> everyone (written by the world alone)
    daa/{run}/join              JoinRequest     an agent without an id -> world
    daa/{run}/join/{session}    Assignment      world -> that agent (the aircraft it is to fly)
    daa/{run}/join/{session}/alive  (liveliness token of that agent while it asks and joins: a
                                    claim counts only while its claimant is there)
    daa/{run}/sitl/{ac}/config  SitlConfig      world -> aircraft ac's daa-sitl process
    daa/{run}/sitl/{ac}/step    SitlStep        world -> that process (its clock)
    daa/{run}/sitl/{ac}/state   SitlState       that process -> world only (the aircraft's truth)
    daa/{run}/sitl/{ac}/alive   (liveliness token of aircraft ac's daa-sitl process)

Arguments are validated, so a bad run id can never inject '/' or wildcards into a key.

What an aircraft's agent may do on the bus is listed once, below (``AGENT_*``); the access control
of a secure run is generated from it (``bus_schemas.security.acl_rules``).
"""
from __future__ import annotations

import re

from .messages import AC_ID_MAX, RUN_ID_PATTERN, SESSION_PATTERN

__all__ = [
    "ROOT",
    "percept",
    "intent",
    "intent_all",
    "cmd",
    "cmd_all",
    "config",
    "tick",
    "control",
    "events",
    "agent_events",
    "agent_events_all",
    "alive",
    "alive_all",
    "world_alive",
    "run_all",
    "join",
    "assignment",
    "claimant",
    "claimant_all",
    "parse_claimant",
    "sitl_config",
    "sitl_step",
    "sitl_state",
    "sitl_alive",
    "sitl_alive_all",
    "parse_sitl",
    "parse_ac",
]

ROOT = "daa"

# What an aircraft's agent may do (leaves below daa/{run}/): the one list the access control is made from.
AGENT_PUTS = ("intent", "cmd", "events")  # under its own ac/{ac}/: what it publishes
AGENT_TOKENS = ("alive",)  # under its own ac/{ac}/: its liveliness token
AGENT_READS_OWN = ("percept", "config")  # under its own ac/{ac}/: what the world tells it alone
AGENT_READS_EVERY_AC = ("intent",)  # under ac/*/: its neighbours' intents
AGENT_READS_RUN = ("tick", "control", "events")  # the world's, run-wide
AGENT_WATCHES = ("world/alive", "ac/*/alive")  # liveliness: the world's and its neighbours'
_RUN = re.compile(RUN_ID_PATTERN)
_AC_KEY = re.compile(rf"{ROOT}/({RUN_ID_PATTERN})/ac/(0|[1-9]\d{{0,4}})/[A-Za-z_]+")
_SITL_KEY = re.compile(rf"{ROOT}/({RUN_ID_PATTERN})/sitl/(0|[1-9]\d{{0,4}})/[A-Za-z_]+")


def _run(run: str) -> str:
    if not isinstance(run, str) or _RUN.fullmatch(run) is None:
        raise ValueError(f"invalid run id {run!r}: must match {RUN_ID_PATTERN}")
    return run


def _ac(ac: int) -> int:
    if isinstance(ac, bool) or not isinstance(ac, int) or not 0 <= ac <= AC_ID_MAX:
        raise ValueError(f"invalid ac_id {ac!r}: must be an int in 0..{AC_ID_MAX}")
    return int(ac)


def _per_ac(run: str, ac: int, leaf: str) -> str:
    return f"{ROOT}/{_run(run)}/ac/{_ac(ac)}/{leaf}"


def _all_ac(run: str, leaf: str) -> str:
    return f"{ROOT}/{_run(run)}/ac/*/{leaf}"


def percept(run: str, ac: int) -> str:
    """What aircraft ``ac`` is told each tick: its own state and its observations of the others."""
    return _per_ac(run, ac, "percept")


def intent(run: str, ac: int) -> str:
    return _per_ac(run, ac, "intent")


def intent_all(run: str) -> str:
    return _all_ac(run, "intent")


def cmd(run: str, ac: int) -> str:
    return _per_ac(run, ac, "cmd")


def cmd_all(run: str) -> str:
    return _all_ac(run, "cmd")


def config(run: str, ac: int) -> str:
    return _per_ac(run, ac, "config")


def tick(run: str) -> str:
    return f"{ROOT}/{_run(run)}/tick"


def control(run: str) -> str:
    return f"{ROOT}/{_run(run)}/control"


def events(run: str) -> str:
    return f"{ROOT}/{_run(run)}/events"


def agent_events(run: str, ac: int) -> str:
    """Where aircraft ``ac``'s agent reports to the world: only that aircraft's credentials may
    write it, so the world takes the aircraft of an event from its key."""
    return _per_ac(run, ac, "events")


def agent_events_all(run: str) -> str:
    return _all_ac(run, "events")


def alive(run: str, ac: int) -> str:
    """Liveliness token key of aircraft ``ac``'s agent."""
    return _per_ac(run, ac, "alive")


def alive_all(run: str) -> str:
    return _all_ac(run, "alive")


def world_alive(run: str) -> str:
    """Liveliness token key of the world hosting the run."""
    return f"{ROOT}/{_run(run)}/world/alive"


def join(run: str) -> str:
    """Where agents started with ``--id auto`` ask the world for an aircraft."""
    return f"{ROOT}/{_run(run)}/join"


def assignment(run: str, session: str) -> str:
    """Where the world answers the agent process ``session``."""
    if not isinstance(session, str) or re.fullmatch(SESSION_PATTERN, session) is None:
        raise ValueError(f"invalid session {session!r}: must match {SESSION_PATTERN}")
    return f"{ROOT}/{_run(run)}/join/{session}"


def claimant(run: str, session: str) -> str:
    """Liveliness token key of the agent process ``session`` while it asks for an aircraft."""
    return f"{assignment(run, session)}/alive"


def claimant_all(run: str) -> str:
    return f"{ROOT}/{_run(run)}/join/*/alive"


def parse_claimant(key: str) -> str | None:
    """The session of a claimant's token key, else None."""
    m = re.fullmatch(rf"{ROOT}/{RUN_ID_PATTERN}/join/({SESSION_PATTERN})/alive", key)
    return m.group(1) if m else None


def _sitl(run: str, ac: int, leaf: str) -> str:
    return f"{ROOT}/{_run(run)}/sitl/{_ac(ac)}/{leaf}"


def sitl_config(run: str, ac: int) -> str:
    return _sitl(run, ac, "config")


def sitl_step(run: str, ac: int) -> str:
    return _sitl(run, ac, "step")


def sitl_state(run: str, ac: int) -> str:
    return _sitl(run, ac, "state")


def sitl_alive(run: str, ac: int) -> str:
    """Liveliness token key of aircraft ``ac``'s ``daa-sitl`` process."""
    return _sitl(run, ac, "alive")


def sitl_alive_all(run: str) -> str:
    return f"{ROOT}/{_run(run)}/sitl/*/alive"


def parse_sitl(key: str) -> int | None:
    """The ac_id in a per-SITL key (e.g. one matched by ``sitl_alive_all``), else None."""
    m = _SITL_KEY.fullmatch(key)
    if m is None:
        return None
    ac = int(m.group(2))
    return ac if ac <= AC_ID_MAX else None


def run_all(run: str) -> str:
    """Everything of one run (for recorders)."""
    return f"{ROOT}/{_run(run)}/**"


def parse_ac(key: str) -> int | None:
    """The ac_id in a per-aircraft key (e.g. one matched by ``intent_all``), else None."""
    m = _AC_KEY.fullmatch(key)
    if m is None:
        return None
    ac = int(m.group(2))
    return ac if ac <= AC_ID_MAX else None
