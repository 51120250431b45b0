"""The logic registry and the named logic presets.

A logic is known by its name through a ``LogicSpec``: its settings model (``bus_schemas.logic_settings``),
the delay policy it uses unless told otherwise, and where its code is (``factory``, "module:callable",
imported only by the agent that flies it: ``agent.logic.build_logic``). The built-in logics are listed
here; a third-party package adds its own through the Python entry-point group ``daa.logics``, each
entry point naming a ``LogicSpec``::

    [project.entry-points."daa.logics"]
    geometric = "daa_geometric:SPEC"

(``examples/daa-geometric`` is such a package.) Whatever names a logic (``daa run --logic``, a scenario
file, ``daa-agent``) looks it up here, so an installed logic is usable everywhere with no change to
this project. The world process reads only the spec (its settings model), never the logic's code.

A preset is a named choice of logic, delay policy and settings, kept as a data file as DAIDALUS keeps
its ``Configurations/*.conf``: the built-in ones are ``presets/*.toml`` beside this module, a user's is
any file of the same shape (``--logic-config FILE``)::

    description = "a longer horizon"   # optional
    logic = "mpc"
    policy = "predict"                 # optional: the logic's own
    [settings]                         # optional: the logic's defaults
    horizon = 200

This module must not import from the ``agent`` or ``world`` packages.
"""
from __future__ import annotations

import logging
import re
import tomllib
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import metadata
from pathlib import Path
from typing import Optional

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from bus_schemas.logic_settings import (AcasXuSettings, BandsSettings, LogicSettings, MpcSettings, MvpSettings,
                                        NoSettings)
from bus_schemas.vocabulary import NO_LOGIC, POLICIES, Policy

log = logging.getLogger("daa.logics")

ENTRY_POINT_GROUP = "daa.logics"
LOGIC_NAME_PATTERN = r"[a-z][a-z0-9_-]{0,31}"  # a logic's or a preset's name: also a table column and a CLI word
PRESETS_DIR = Path(__file__).with_name("presets")


class LogicError(ValueError):
    """An unknown logic or preset, a logic that cannot be loaded, or settings it refuses (named)."""


@dataclass(frozen=True)
class LogicSpec:
    """What the project knows of a logic without running it.

    ``factory`` is "module:callable"; the agent calls it as ``factory(setup, settings)`` with an
    ``agent.logic.LogicSetup`` and a validated instance of ``settings``, and it returns an object
    that follows the ``agent.logic.Logic`` protocol.
    """

    name: str
    settings: type[LogicSettings]
    factory: str
    policy: Policy = "common"  # the delay policy it flies unless told otherwise
    summary: str = ""
    source: str = field(default="built-in", compare=False)  # "built-in" or the entry point's distribution

    def __post_init__(self):
        if not re.fullmatch(LOGIC_NAME_PATTERN, self.name):
            raise LogicError(f"logic name {self.name!r} must match {LOGIC_NAME_PATTERN}")
        if not (isinstance(self.settings, type) and issubclass(self.settings, LogicSettings)):
            raise LogicError(f"logic {self.name}: settings must be a subclass of bus_schemas.logic_settings."
                             f"LogicSettings, got {self.settings!r}")
        if not re.fullmatch(r"[A-Za-z_][\w.]*:[A-Za-z_][\w.]*", self.factory):
            raise LogicError(f"logic {self.name}: factory must be 'module:callable', got {self.factory!r}")
        if self.policy not in POLICIES:
            raise LogicError(f"logic {self.name}: policy must be one of {', '.join(POLICIES)}, got {self.policy!r}")


BUILTIN: tuple[LogicSpec, ...] = (
    LogicSpec("mpc", MpcSettings, "agent.mpc_logic:build", "predict", "intent-aware MPC (paper eq. (2); ours: sided)"),
    LogicSpec("acasxu", AcasXuSettings, "agent.acasxu.logic:build", "common", "ACAS Xu research networks"),
    LogicSpec("mvp", MvpSettings, "agent.mvp:build", "common", "BlueSky's Modified Voltage Potential, heading only"),
    LogicSpec("bands", BandsSettings, "agent.bands:build", "common", "DAIDALUS-style DO-365 direction bands"),
    LogicSpec(NO_LOGIC, NoSettings, "agent.core:build_route_follower", "common", "no DAA: flies its route, blind"),
)


@lru_cache(maxsize=1)
def _registry() -> tuple[dict[str, LogicSpec], dict[str, str]]:
    """The logics by name, and the entry points that could not be used (name -> why)."""
    specs = {s.name: s for s in BUILTIN}
    broken: dict[str, str] = {}
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        where = f"entry point {ep.name} = {ep.value!r}" + (f" of {ep.dist.name}" if ep.dist is not None else "")
        if ep.name in specs:
            broken[ep.name] = f"{where} is ignored: {ep.name!r} is already the {specs[ep.name].source} logic"
            log.warning("%s", broken[ep.name])
            continue
        try:
            spec = ep.load()
            if callable(spec) and not isinstance(spec, LogicSpec):
                spec = spec()
            if not isinstance(spec, LogicSpec):
                raise LogicError(f"it names {type(spec).__name__}, not a bus_schemas.logics.LogicSpec")
            if spec.name != ep.name:
                raise LogicError(f"its LogicSpec is named {spec.name!r}")
        except Exception as err:  # a broken plugin is named when its logic is asked for, never fatal to others
            broken[ep.name] = f"{where} cannot be loaded: {type(err).__name__}: {err}"
            log.warning("%s", broken[ep.name])
            continue
        specs[ep.name] = LogicSpec(spec.name, spec.settings, spec.factory, spec.policy, spec.summary,
                                   source=f"{ep.dist.name}=={ep.dist.version}" if ep.dist is not None else ep.value)
    return specs, broken


def refresh() -> None:
    """Forget the registry (after a package was installed in this process's lifetime: tests)."""
    _registry.cache_clear()
    preset_names.cache_clear()


def logic_names() -> tuple[str, ...]:
    return tuple(_registry()[0])


def logic_spec(name: str) -> LogicSpec:
    specs, broken = _registry()
    if name in specs:
        return specs[name]
    if name in broken:
        raise LogicError(f"logic {name!r}: {broken[name]}")
    raise LogicError(f"unknown logic {name!r}; the logics installed are {', '.join(specs)} "
                     f"(a package adds one through the entry-point group {ENTRY_POINT_GROUP!r})")


def describe_errors(err: ValidationError, prefix: str = "") -> str:
    """One line per refused field, named (``horizon: Input should be ...``)."""
    out = []
    for e in err.errors():
        loc = ".".join(str(p) for p in e["loc"] if not str(p).startswith("function-"))
        msg = e["msg"].removeprefix("Value error, ")
        out.append(f"{prefix}{loc}: {msg}" if loc else f"{prefix}{msg}")
    return "; ".join(out)


def validate_settings(logic: str, settings: dict | LogicSettings | None) -> LogicSettings:
    """``settings`` (a mapping of names to values) checked by the logic's model, defaults resolved;
    a LogicError names the logic and each refused field."""
    spec = logic_spec(logic)
    if isinstance(settings, spec.settings):
        return settings
    try:
        return spec.settings.model_validate(dict(settings or {}))
    except ValidationError as err:
        raise LogicError(f"logic {logic} settings: {describe_errors(err)}") from None


# -- presets ----------------------------------------------------------------------------------------
class Preset(BaseModel):
    """A named choice of logic, delay policy and settings (a preset file, or a logic's defaults)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)

    name: str = Field(pattern=LOGIC_NAME_PATTERN)
    logic: str = Field(pattern=LOGIC_NAME_PATTERN)
    policy: Optional[Policy] = None  # None: the logic's own (LogicSpec.policy)
    settings: dict[str, float | int | bool | str] = Field(default_factory=dict, max_length=64)
    description: str = Field("", max_length=256)
    source: str = Field("built-in", exclude=True)

    def resolved_policy(self) -> str:
        return self.policy or logic_spec(self.logic).policy

    def resolved_settings(self) -> LogicSettings:
        return validate_settings(self.logic, self.settings)


def _read_preset(path: Path, name: str | None = None) -> Preset:
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as err:
        raise LogicError(f"{path}: cannot read the logic configuration ({err.strerror})") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise LogicError(f"{path}: not valid TOML ({err})") from None
    data.setdefault("name", name or path.stem)
    try:
        p = Preset.model_validate({**data, "source": str(path)})
    except ValidationError as err:
        raise LogicError(f"{path}: invalid logic configuration: {describe_errors(err)}") from None
    try:
        p.resolved_settings()
    except LogicError as err:
        raise LogicError(f"{path}: {err}") from None
    return p


@lru_cache(maxsize=1)
def preset_names() -> tuple[str, ...]:
    """The built-in presets, then every installed logic that no preset is named after (its defaults)."""
    files = tuple(sorted(p.stem for p in PRESETS_DIR.glob("*.toml")))
    return files + tuple(n for n in logic_names() if n not in files and n != NO_LOGIC)


def preset(name: str) -> Preset:
    """A built-in preset by name (``presets/NAME.toml``), or an installed logic on its defaults."""
    path = PRESETS_DIR / f"{name}.toml"
    if re.fullmatch(LOGIC_NAME_PATTERN, name) and path.is_file():
        return _read_preset(path)
    if name == NO_LOGIC:
        return Preset(name=name, logic=name)
    try:
        logic_spec(name)
    except LogicError as err:
        raise LogicError(f"{err}; the presets are {', '.join(preset_names())}") from None
    return Preset(name=name, logic=name, source=logic_spec(name).source)


def load_preset(path: str | Path) -> Preset:
    """A user's logic configuration file (the presets' shape); its name is its ``name`` or file stem."""
    return _read_preset(Path(path))


def choose(name_or_file: str) -> Preset:
    """``--logic`` / ``--logic-config``'s value: a preset or logic name, or a preset file's path."""
    if name_or_file.endswith(".toml") or "/" in name_or_file:
        return load_preset(name_or_file)
    return preset(name_or_file)


def setting_value(text: str):
    """``--set``'s value: a TOML scalar (1, 2.5, true, "x"), else the text itself (``--set multi_threat=worst``)."""
    try:
        v = tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text
    if isinstance(v, (dict, list)):
        raise LogicError(f"--set: a setting is a single value, got {text!r}")
    return v


def parse_sets(items) -> dict:
    """``--set NAME=VALUE`` options as a mapping (checked later, by the logic's model)."""
    out = {}
    for item in items or []:
        name, sep, value = item.partition("=")
        if not sep or not name.strip():
            raise LogicError(f"--set must be NAME=VALUE, got {item!r}")
        out[name.strip()] = setting_value(value.strip())
    return out


def choose_with(logic: str | None, logic_config: str | None, sets=(), extra: dict | None = None,
                default: str = "mpc") -> tuple[Preset, dict]:
    """What ``--logic`` / ``--logic-config`` name (the default preset if neither), with ``--set``
    and ``extra`` settings laid over the preset's: the preset and its settings, checked by the
    logic's model (``LogicSettings.as_wire``)."""
    if logic is not None and logic_config is not None:
        raise LogicError("--logic and --logic-config both name the logic: give one")
    p = choose(str(logic_config)) if logic_config is not None else choose(logic or default)
    settings = validate_settings(p.logic, {**p.settings, **parse_sets(sets), **(extra or {})}).as_wire()
    return p, settings
