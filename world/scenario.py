"""Scenarios: what is true at the start of a run, read from TOML and validated.

A scenario file is a user-facing edge, so it is written in the units pilots and analysts use
(metres for positions, aviation track in degrees clockwise from north, knots) and converted to SI
here, once. Example (``scenarios/paper_90deg.toml``)::

    name = "paper-90deg-120kt"
    duration_s = 600
    seed = 1
    delay = "auto"            # auto | quick | slow | stoch | seconds
    sensor_errors = false

    [[aircraft]]
    id = 1
    x_m = 0.0
    y_m = -18520.0
    alt_ft = 8000
    track_deg = 0             # aviation: clockwise from north
    speed_kt = 120
    equipped = false
    route = [ { x_m = 0.0, y_m = 18520.0, track_deg = 0 } ]

The logic is any registered logic (``bus_schemas.logics``: mpc, acasxu, none, or one a package adds);
its settings go in a ``[logic_settings]`` table, checked against the logic's own model at load
(``bus_schemas.logic_settings``), so ``horizon = 5`` is refused here, naming the field, and the
scenario holds them with every default resolved. An aircraft may fly another logic (``logic`` on
the aircraft, with its own ``logic_settings = { ... }``).

Optional: ``dynamics = "sitl"`` on an aircraft flies it on ``daa-sitl`` (JSBSim behind the MAVLink
adapter) instead of the unicycle; such a scenario needs an ``[origin]`` table (``lat_deg``,
``lon_deg``, ``alt_m``: the geodetic point of the ENU frame's origin).

Validation refuses unknown keys, NaN and infinities, non-positive speeds, missing routes, and
duplicate ids, with a message that names the field.
"""
from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path
from typing import Literal, Optional

from pydantic import (BaseModel, ConfigDict, Field, ValidationError, ValidationInfo, field_validator,
                      model_validator)

from bus_schemas.logics import LOGIC_NAME_PATTERN, LogicError, logic_spec, validate_settings
from bus_schemas.units import FT, KT, aviation_heading_deg_to_sigma
from bus_schemas.vocabulary import NO_LOGIC, DelayName, Policy

SettingsTable = dict[str, float | int | bool | str]
# Keys of earlier scenario formats, and what replaced them
_RENAMED = {"logic_params": "the [logic_settings] table (checked against the logic's settings)",
            "variant": "[logic_settings] variant = ... (an MPC setting)"}


class ScenarioError(ValueError):
    """A scenario that cannot be run; the message names the file and the field."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


class WaypointSpec(_Strict):
    x_m: float
    y_m: float
    track_deg: float = Field(ge=-360.0, le=720.0)

    @property
    def sigma(self) -> float:
        return aviation_heading_deg_to_sigma(self.track_deg)


class OriginSpec(_Strict):
    """The geodetic origin of the run's local ENU frame (WGS-84)."""

    lat_deg: float = Field(ge=-89.0, le=89.0)  # not at a pole: east and north must be defined
    lon_deg: float = Field(ge=-180.0, le=180.0)
    alt_m: float = Field(default=0.0, ge=-1000.0, le=20000.0)


class AirspaceSpec(_Strict):
    """The airspace of a traffic run: a circle about (x_m, y_m). An aircraft that has been inside
    it leaves the run at the first sample it is outside (it is no longer flown, observed or
    scored), as BlueSky's experiment area deletes the aircraft that leave it."""

    radius_m: float = Field(gt=0.0, le=2.0e6)
    x_m: float = 0.0
    y_m: float = 0.0


class _Delayed(_Strict):
    """What a scenario and its aircraft share: a delay (named or seconds), and the keys of earlier
    formats refused with what replaced them."""

    @model_validator(mode="before")
    @classmethod
    def _renamed(cls, data):
        return _refuse_renamed(data)

    @field_validator("delay", check_fields=False)
    @classmethod
    def _delay_nonneg(cls, v):
        if isinstance(v, float) and not (v >= 0.0):
            raise ValueError("delay in seconds must be >= 0")
        return v


class AircraftSpec(_Delayed):
    id: int = Field(ge=0, le=65535)
    x_m: float
    y_m: float
    alt_ft: float = Field(default=8000.0, ge=-1000.0, le=60000.0)
    track_deg: float = Field(ge=-360.0, le=720.0)
    speed_kt: float = Field(gt=0.0, le=700.0)
    equipped: bool = True
    logic: Optional[str] = Field(None, pattern=LOGIC_NAME_PATTERN)  # None: the scenario's logic if equipped
    logic_settings: Optional[SettingsTable] = Field(None, max_length=64)  # its logic's; None: the scenario's
    route: list[WaypointSpec] = Field(min_length=1)
    delay: float | DelayName | None = None  # None: scenario's delay
    dynamics: Literal["sitl"] | None = None  # None: the paper's unicycle; "sitl": daa-sitl (JSBSim)
    # s: when the aircraft enters the run at (x_m, y_m) (traffic: a flight spawned mid-run); before
    # it, it is not flown, observed or scored. 0: from the start, as every aircraft of the paper
    enter_s: float = Field(default=0.0, ge=0.0)

    @property
    def speed(self) -> float:
        return self.speed_kt * KT

    @property
    def z(self) -> float:
        return self.alt_ft * FT

    @property
    def sigma(self) -> float:
        return aviation_heading_deg_to_sigma(self.track_deg)


class Scenario(_Delayed):
    name: str = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$")
    duration_s: float = Field(default=600.0, gt=0.0, le=86400.0)
    dt_s: float = Field(default=1.0, gt=0.0, le=10.0)
    seed: int = Field(default=0, ge=0, lt=2**63)
    delay: float | DelayName = "auto"
    sensor_errors: bool = False
    logic: str = Field("mpc", pattern=LOGIC_NAME_PATTERN)  # a registered logic (bus_schemas.logics)
    policy: Policy = "predict"
    aircraft: list[AircraftSpec] = Field(min_length=1, max_length=1000)
    # the logic's settings (bus_schemas.logic_settings), every default resolved once validated
    logic_settings: SettingsTable = Field(default_factory=dict, max_length=64, validate_default=True)
    origin: OriginSpec | None = None  # geodetic origin of the ENU frame; needed by "sitl" aircraft
    # m: an aircraft observes the others within this horizontal range of it (true distance), none
    # beyond. None: every aircraft observes every other, as in the paper (§II-C: the sensor errors
    # are the only limit of surveillance)
    surveillance_range_m: float | None = Field(default=None, gt=0.0)
    airspace: AirspaceSpec | None = None  # None: no aircraft leaves before the end (the paper's runs)

    @field_validator("logic")
    @classmethod
    def _known_logic(cls, v):
        try:
            logic_spec(v)
        except LogicError as err:
            raise ValueError(str(err)) from None
        return v

    @field_validator("logic_settings")
    @classmethod
    def _logic_settings(cls, v, info: ValidationInfo):
        logic = info.data.get("logic")
        if logic is None:  # the logic itself was refused (and named)
            return v
        return _checked_settings(logic, v)

    @model_validator(mode="after")
    def _aircraft_logics(self):
        for a in self.aircraft:
            lg = a.logic or self.logic
            try:
                logic_spec(lg)
            except LogicError as err:
                raise ValueError(f"aircraft id {a.id}: {err}") from None
            if a.logic_settings is not None:
                try:
                    object.__setattr__(a, "logic_settings", _checked_settings(lg, a.logic_settings))
                except ValueError as err:
                    raise ValueError(f"aircraft id {a.id}: {err}") from None
        return self

    @model_validator(mode="after")
    def _unique_ids(self):
        ids = [a.id for a in self.aircraft]
        if len(set(ids)) != len(ids):
            raise ValueError(f"aircraft ids must be unique, got {ids}")
        return self

    @model_validator(mode="after")
    def _sitl_needs_origin(self):
        sitl = [a.id for a in self.aircraft if a.dynamics == "sitl"]
        if sitl and self.origin is None:
            raise ValueError(f"aircraft {sitl} fly dynamics 'sitl': the scenario needs an [origin] "
                             "(lat_deg, lon_deg, alt_m) to place them on the Earth")
        return self

    @model_validator(mode="after")
    def _enter_within_run(self):
        for a in self.aircraft:
            if a.enter_s >= self.duration_s:
                raise ValueError(f"aircraft id {a.id}: enter_s = {a.enter_s:g} s is not before the end of the "
                                 f"run (duration_s = {self.duration_s:g} s)")
            if a.enter_s > 0 and a.dynamics == "sitl":
                raise ValueError(f"aircraft id {a.id}: an aircraft on dynamics 'sitl' flies from the start "
                                 "(enter_s = 0): its autopilot is flown from the first step")
        return self

    @model_validator(mode="after")
    def _delay_within_run(self):
        # a delay line holds one command per step of the delay: one longer than the run would never
        # act, and a huge one would exhaust memory before the run starts
        for where, d in [("delay", self.delay)] + [(f"aircraft id {a.id}: delay", a.delay) for a in self.aircraft]:
            if isinstance(d, float) and d > self.duration_s:
                raise ValueError(f"{where} = {d:g} s is longer than the run (duration_s = {self.duration_s:g} s): "
                                 "no command would ever act")
        return self

    def aircraft_logic(self, ac: AircraftSpec) -> str:
        if not ac.equipped:
            return NO_LOGIC
        return ac.logic or self.logic

    def aircraft_settings(self, ac: AircraftSpec) -> dict:
        """The settings of the logic the aircraft flies, every default resolved."""
        lg = self.aircraft_logic(ac)
        if ac.logic_settings is not None:
            return dict(ac.logic_settings)
        if lg == self.logic:
            return dict(self.logic_settings)
        return validate_settings(lg, {}).as_wire()

    def aircraft_delay(self, ac: AircraftSpec):
        return self.delay if ac.delay is None else ac.delay

    @property
    def n_steps(self) -> int:
        return int(round(self.duration_s / self.dt_s))


def _refuse_renamed(data):
    if isinstance(data, dict):
        old = [k for k in _RENAMED if k in data]
        if old:
            raise ValueError("; ".join(f"{k} is no longer a scenario key: use {_RENAMED[k]}" for k in old))
    return data


def _checked_settings(logic: str, table: dict) -> dict:
    try:
        return validate_settings(logic, table).as_wire()
    except LogicError as err:
        raise ValueError(str(err)) from None


def _describe(err: ValidationError, data: dict | None = None) -> str:
    """One line per error, its field named; an aircraft is named by its id as well as its position
    in the list (``aircraft.1 (id 2).track_deg``), since positions count from 0."""
    lines = []
    acs = data.get("aircraft") if isinstance(data, dict) else None
    for e in err.errors():
        parts = [str(p) for p in e["loc"] if not (isinstance(p, str) and p.startswith("function-"))]
        if len(parts) >= 2 and parts[0] == "aircraft" and parts[1].isdigit() and isinstance(acs, list):
            i = int(parts[1])
            if i < len(acs) and isinstance(acs[i], dict) and "id" in acs[i]:
                parts[1] = f"{i} (id {acs[i]['id']})"
        loc = ".".join(parts)
        lines.append(f"  {loc or '<root>'}: {e['msg']}")
    return "\n".join(lines)


def scenario_from_dict(data: dict, source: str = "<dict>") -> Scenario:
    try:
        return Scenario.model_validate(data)
    except ValidationError as err:
        raise ScenarioError(f"{source}: invalid scenario\n{_describe(err, data)}") from None


def load_scenario(path: str | Path) -> Scenario:
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as err:
        raise ScenarioError(f"{path}: cannot read scenario file ({err.strerror})") from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise ScenarioError(f"{path}: not valid TOML ({err})") from None
    # TOML has nan/inf literals: refuse them here too, naming the field.
    bad = _non_finite(data)
    if bad:
        raise ScenarioError(f"{path}: invalid scenario\n  {bad}: NaN or infinity is not allowed")
    return scenario_from_dict(data, str(path))


def _non_finite(obj, prefix: str = "") -> str | None:
    if isinstance(obj, float) and not math.isfinite(obj):
        return prefix or "<root>"
    if isinstance(obj, dict):
        for k, v in obj.items():
            hit = _non_finite(v, f"{prefix}.{k}" if prefix else str(k))
            if hit:
                return hit
    if isinstance(obj, list):
        for i, v in enumerate(obj):
            hit = _non_finite(v, f"{prefix}.{i}")
            if hit:
                return hit
    return None


def to_toml_dict(s: Scenario) -> dict:
    """The scenario as plain data (for writing TOML and for recording the run settings)."""
    return s.model_dump(mode="json", exclude_none=True)


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError("TOML scenario values must be finite")
        r = repr(v)
        return r if any(c in r for c in ".en") else r + ".0"
    if isinstance(v, str):
        return json.dumps(v)  # a TOML basic string (JSON escapes are TOML escapes)
    raise TypeError(f"cannot write {type(v).__name__} to a scenario file")


def _toml_key(k: str) -> str:
    return k if k and all(c.isalnum() or c in "_-" for c in k) else json.dumps(k)


def dump_toml(s: Scenario) -> str:
    """The scenario as a TOML scenario file; ``load_scenario`` reads it back equal."""
    d = to_toml_dict(s)
    lines = [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in d.items() if not isinstance(v, (list, dict))]
    for table in ("logic_settings", "origin", "airspace"):
        if d.get(table):
            lines += ["", f"[{table}]"] + [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in d[table].items()]
    for ac in d["aircraft"]:
        lines += ["", "[[aircraft]]"]
        lines += [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in ac.items() if k not in ("route", "logic_settings")]
        if "logic_settings" in ac:
            lines.append("logic_settings = { " + ", ".join(f"{_toml_key(k)} = {_toml_value(v)}"
                                                           for k, v in ac["logic_settings"].items()) + " }")
        lines.append("route = [")
        lines += ["    { " + ", ".join(f"{_toml_key(k)} = {_toml_value(v)}" for k, v in w.items()) + " },"
                  for w in ac["route"]]
        lines.append("]")
    return "\n".join(lines) + "\n"
