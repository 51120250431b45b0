"""Wire formats of the bus: the one place that defines messages (like PX4 uORB / ROS msg files).

- ``messages``: the versioned message dataclasses (SI units, ENU) and their validation rules;
- ``codec``: msgpack ``encode`` / validating ``decode`` (``DecodeError``, ``DecodeStats``, ``safe_decode``);
- ``keys``: the key expressions each message is published on;
- ``bus``: the ``Bus`` interface and the in-process ``InMemoryBus``;
- ``units``: SI conversion constants and heading helpers for the edges.

This package must not import from ``agent`` or ``world``.
"""
from .codec import DecodeError, DecodeStats, EncodeError, decode, encode, safe_decode
from .messages import (
    SCHEMA_VERSION,
    AgentConfig,
    AircraftState,
    Assignment,
    Command,
    Event,
    Intent,
    JoinRequest,
    Observation,
    Percept,
    Plan,
    RunControl,
    SitlConfig,
    SitlState,
    SitlStep,
    Tick,
    Waypoint,
)

__all__ = [
    "SCHEMA_VERSION",
    "AgentConfig",
    "AircraftState",
    "Assignment",
    "Command",
    "Event",
    "Intent",
    "JoinRequest",
    "Observation",
    "Percept",
    "Plan",
    "RunControl",
    "SitlConfig",
    "SitlState",
    "SitlStep",
    "Tick",
    "Waypoint",
    "DecodeError",
    "DecodeStats",
    "EncodeError",
    "decode",
    "encode",
    "safe_decode",
]
