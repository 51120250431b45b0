"""Encode messages to msgpack and decode them back, validating everything on the way in.

Wire format: a msgpack map ``{"v": SCHEMA_VERSION, "type": <class name>, <field>: <value>, ...}``.
Nested messages (``Waypoint``, ``Plan``) are maps of their fields; lists are arrays; floats are
float64, so values round-trip bit-exactly; a plan's points (``messages.PackedXY``) are one bin of
little-endian float64.

Validation is not written per message: at import, a spec tree is built for every class in
``messages.MESSAGE_TYPES`` from its dataclass field types plus ``messages.RULES`` (ranges, lengths,
patterns, choices) and ``messages.CHECKS`` (cross-field). ``decode`` runs the payload through it;
``encode`` runs the outgoing message through the same spec, so a sender cannot publish what a
receiver would reject.

Every rejection raises ``DecodeError`` (a ``ValueError``) whose ``reason`` names the field and the
problem, e.g. ``"Command.turn_rate: not finite"``; the offending value or other specifics go in
``detail``. Reasons come from a small fixed vocabulary so they can be counted (``DecodeStats``).
Receivers should use ``safe_decode`` so that a corrupt message never crashes them.
"""
from __future__ import annotations

import dataclasses
import logging
import math
import re
import threading
import types
import typing
from collections.abc import Callable, Mapping
from typing import Any, TypeVar

import msgpack
import numpy as np

from .fastpath import Unfit, compile_encoder, compile_struct
from .messages import CHECKS, MAX_STR_LEN, MESSAGE_TYPES, RULES, SCHEMA_VERSION, PackedXY, Rule

__all__ = [
    "MAX_PAYLOAD_BYTES",
    "SchemaError",
    "DecodeError",
    "EncodeError",
    "encode",
    "decode",
    "DecodeStats",
    "safe_decode",
    "TYPES_BY_NAME",
]

MAX_PAYLOAD_BYTES = 256 * 1024  # checked before unpacking; encode refuses larger messages too

_log = logging.getLogger(__name__)
_HEADER_KEYS = ("v", "type")
T = TypeVar("T")


class SchemaError(ValueError):
    """A message that does not conform to the schema. ``reason``: "<field>: <problem>"."""

    def __init__(self, reason: str, detail: str = ""):
        self.reason = reason
        self.detail = detail
        super().__init__(f"{reason} ({detail})" if detail else reason)


class DecodeError(SchemaError):
    """A received payload was rejected."""


class EncodeError(SchemaError):
    """An outgoing message does not conform to the schema (or cannot be packed)."""


def _short(value: Any, limit: int = 60) -> str:
    """repr of an offending value for ``detail``, bounded in length."""
    try:
        r = repr(value)
    except Exception:  # pragma: no cover - repr of plain msgpack values does not fail
        r = f"<{type(value).__name__}>"
    return r if len(r) <= limit else r[: limit - 3] + "..."


def _tname(value: Any) -> str:
    return "nil" if value is None else type(value).__name__


# --- spec nodes ----------------------------------------------------------------------------------
# Each node has check(value, path) -> decoded value (raises DecodeError) and to_wire(value) ->
# plain msgpack-able value (best effort: no validation, never raises).


class _Node:
    def check(self, value: Any, path: str) -> Any:  # pragma: no cover - abstract
        raise NotImplementedError

    def to_wire(self, value: Any) -> Any:
        return value


def _check_bounds(value: float | int, rule: Rule, path: str) -> None:
    if rule.lo is not None and (value <= rule.lo if rule.lo_open else value < rule.lo):
        raise DecodeError(f"{path}: out of range", f"{_short(value)} {_interval(rule)}")
    if rule.hi is not None and (value >= rule.hi if rule.hi_open else value > rule.hi):
        raise DecodeError(f"{path}: out of range", f"{_short(value)} {_interval(rule)}")


def _interval(rule: Rule) -> str:
    lo = "(-inf" if rule.lo is None else ("(" if rule.lo_open else "[") + repr(rule.lo)
    hi = "inf)" if rule.hi is None else repr(rule.hi) + (")" if rule.hi_open else "]")
    return f"not in {lo}, {hi}"


def _check_len(n: int, rule: Rule, path: str) -> None:
    if rule.max_len is not None and n > rule.max_len:
        raise DecodeError(f"{path}: too long", f"{n} > {rule.max_len}")
    if n < rule.min_len:
        raise DecodeError(f"{path}: too short", f"{n} < {rule.min_len}")


def _at_index(e: DecodeError, elem_path: str, index: int) -> DecodeError:
    """Put the failing element's index into a reason built with the placeholder path "x[]"."""
    return DecodeError(e.reason.replace(elem_path, f"{elem_path[:-2]}[{index}]", 1), e.detail)


_INF = float("inf")


class _Float(_Node):
    """float64, finite; ints (not bools) are accepted and converted."""
    kind = "float"  # for the fast path (bus_schemas.fastpath)

    def __init__(self, rule: Rule):
        self.rule = rule

    def check(self, value: Any, path: str) -> float:
        if type(value) is float and -_INF < value < _INF:  # fast path: finite plain float
            rule = self.rule
            if (rule.lo is None or value > rule.lo or (value == rule.lo and not rule.lo_open)) and (
                rule.hi is None or value < rule.hi or (value == rule.hi and not rule.hi_open)
            ):
                return value
        if isinstance(value, bool) or not isinstance(value, (float, int)):
            raise DecodeError(f"{path}: expected float", f"got {_tname(value)}")
        if isinstance(value, int):
            try:
                value = float(value)
            except OverflowError:
                raise DecodeError(f"{path}: out of range", "integer too large") from None
        else:
            value = float(value)  # a float subclass (e.g. numpy.float64) becomes a plain float
        if not math.isfinite(value):
            raise DecodeError(f"{path}: not finite", _short(value))
        _check_bounds(value, self.rule, path)
        return value

    def to_wire(self, value: Any) -> Any:
        if type(value) is float:
            return value
        if isinstance(value, (bool, np.bool_)):
            return bool(value)  # left for check() to reject
        if isinstance(value, (np.floating, np.integer, int, float)):
            try:
                return float(value)
            except OverflowError:
                return value
        if isinstance(value, np.ndarray) and value.ndim == 0:
            return self.to_wire(value.item())
        return value


class _Int(_Node):
    """An integer (bools are not integers)."""
    kind = "int"  # for the fast path (bus_schemas.fastpath)

    def __init__(self, rule: Rule):
        self.rule = rule

    def check(self, value: Any, path: str) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise DecodeError(f"{path}: expected int", f"got {_tname(value)}")
        value = int(value)
        _check_bounds(value, self.rule, path)
        return value

    def to_wire(self, value: Any) -> Any:
        if isinstance(value, np.integer):
            return int(value)
        if isinstance(value, np.ndarray) and value.ndim == 0:
            return self.to_wire(value.item())
        return value


class _Bool(_Node):
    kind = "bool"  # for the fast path (bus_schemas.fastpath)
    def __init__(self, rule: Rule):
        self.rule = rule

    def check(self, value: Any, path: str) -> bool:
        if not isinstance(value, bool):
            raise DecodeError(f"{path}: expected bool", f"got {_tname(value)}")
        return value

    def to_wire(self, value: Any) -> Any:
        return bool(value) if isinstance(value, np.bool_) else value


class _Str(_Node):
    kind = "str"  # for the fast path (bus_schemas.fastpath)
    def __init__(self, rule: Rule):
        if rule.max_len is None and rule.choices is None and rule.pattern is None:
            rule = dataclasses.replace(rule, max_len=MAX_STR_LEN)
        self.rule = rule
        self.regex = re.compile(rule.pattern) if rule.pattern else None

    def check(self, value: Any, path: str) -> str:
        if not isinstance(value, str):
            raise DecodeError(f"{path}: expected str", f"got {_tname(value)}")
        value = str(value)
        rule = self.rule
        if rule.choices is not None:
            if value not in rule.choices:
                raise DecodeError(f"{path}: not an allowed value", _short(value))
            return value
        _check_len(len(value), rule, path)
        if self.regex is not None and self.regex.fullmatch(value) is None:
            raise DecodeError(f"{path}: bad format", f"{_short(value)} !~ {rule.pattern}")
        return value

    def to_wire(self, value: Any) -> Any:
        return str(value) if isinstance(value, np.str_) else value


class _Optional(_Node):
    kind = "optional"  # for the fast path (bus_schemas.fastpath)
    def __init__(self, inner: _Node):
        self.inner = inner

    def check(self, value: Any, path: str) -> Any:
        return None if value is None else self.inner.check(value, path)

    def to_wire(self, value: Any) -> Any:
        return None if value is None else self.inner.to_wire(value)


class _Scalar(_Node):
    """A union of scalar types, e.g. float | int | str | bool: each value keeps its own type."""
    kind = "scalar"  # for the fast path (bus_schemas.fastpath)

    def __init__(self, members: list[type], rule: Rule):
        self.members = members
        self.nodes = {t: _SCALARS[t](rule) for t in members}
        self.names = " | ".join(t.__name__ for t in members)

    def check(self, value: Any, path: str) -> Any:
        # Exact wire type picks the member: bool before int (bool is an int in Python).
        for t in (bool, int, float, str):
            if t in self.nodes and isinstance(value, t) and (t is not int or not isinstance(value, bool)):
                return self.nodes[t].check(value, path)
        if float in self.nodes and int not in self.nodes and isinstance(value, int) and not isinstance(value, bool):
            return self.nodes[float].check(value, path)
        raise DecodeError(f"{path}: expected {self.names}", f"got {_tname(value)}")

    def to_wire(self, value: Any) -> Any:
        if isinstance(value, np.ndarray) and value.ndim == 0:
            value = value.item()
        if isinstance(value, np.generic):
            return value.item()
        return value


_SCALARS: dict[type, type[_Node]] = {float: _Float, int: _Int, bool: _Bool, str: _Str}


def _as_sequence(value: Any) -> Any:
    """numpy arrays and tuples become lists for the wire; anything else is left for check()."""
    if isinstance(value, np.ndarray):
        return value.tolist() if value.ndim > 0 else value
    if isinstance(value, tuple):
        return list(value)
    return value


class _List(_Node):
    kind = "list"  # for the fast path (bus_schemas.fastpath)
    def __init__(self, elem: _Node, rule: Rule):
        self.elem = elem
        self.rule = rule

    def check(self, value: Any, path: str) -> list:
        if not isinstance(value, list):
            raise DecodeError(f"{path}: expected list", f"got {_tname(value)}")
        _check_len(len(value), self.rule, path)
        check = self.elem.check
        elem_path = path + "[]"  # the index is filled in only on error (keeps big lists fast)
        out: list = []
        try:
            for v in value:
                out.append(check(v, elem_path))
        except DecodeError as e:
            raise _at_index(e, elem_path, len(out)) from None
        return out

    def to_wire(self, value: Any) -> Any:
        value = _as_sequence(value)
        if not isinstance(value, list):
            return value
        to_wire = self.elem.to_wire
        return [to_wire(v) for v in value]


class _Tuple(_Node):
    """A fixed-length tuple, on the wire an array of that length."""
    kind = "tuple"  # for the fast path (bus_schemas.fastpath)

    def __init__(self, items: list[_Node]):
        self.items = items

    def check(self, value: Any, path: str) -> tuple:
        n = len(self.items)
        if not isinstance(value, list):
            raise DecodeError(f"{path}: expected list of {n}", f"got {_tname(value)}")
        if len(value) != n:
            raise DecodeError(f"{path}: expected list of {n}", f"got {len(value)} elements")
        elem_path = path + "[]"
        out: list = []
        try:
            for node, v in zip(self.items, value):
                out.append(node.check(v, elem_path))
        except DecodeError as e:
            raise _at_index(e, elem_path, len(out)) from None
        return tuple(out)

    def to_wire(self, value: Any) -> Any:
        value = _as_sequence(value)
        if not isinstance(value, list) or len(value) != len(self.items):
            return value
        return [node.to_wire(v) for node, v in zip(self.items, value)]


class _Packed(_Node):
    """Points of ``width`` float64 coordinates packed in one bin (``messages.PackedXY``): decoded to a
    read-only (n, width) array, checked in bulk; a rejection names the first offending value as the
    list form did (``Plan.xy[7][1]: not finite``)."""
    kind = "packed"  # for the fast path (bus_schemas.fastpath): check() is already bulk
    _DTYPE = np.dtype("<f8")

    def __init__(self, rule: Rule, coord: Rule, width: int = 2):
        self.rule, self.coord, self.width = rule, coord, width
        self._lo = -_INF if coord.lo is None else coord.lo
        self._hi = _INF if coord.hi is None else coord.hi

    def check(self, value: Any, path: str) -> np.ndarray:
        if not isinstance(value, (bytes, bytearray)):
            raise DecodeError(f"{path}: expected packed float64", f"got {_tname(value)}")
        point = 8 * self.width
        if len(value) % point:
            raise DecodeError(f"{path}: not whole points", f"{len(value)} bytes, {point} a point")
        n = len(value) // point
        _check_len(n, self.rule, path)
        arr = np.frombuffer(bytes(value), dtype=self._DTYPE).reshape(n, self.width)
        if arr.dtype != np.float64:  # a big-endian machine: native order, still read-only
            arr = arr.astype(np.float64)
            arr.flags.writeable = False
        if n and self._lo < arr.min() and arr.max() < self._hi:  # two reductions (NaN fails both)
            return arr
        finite = np.isfinite(arr)
        if not finite.all():
            i, j = np.argwhere(~finite)[0]
            raise DecodeError(f"{path}[{i}][{j}]: not finite", _short(float(arr[i, j])))
        r = self.coord
        bad = (arr <= self._lo if r.lo_open else arr < self._lo) | (arr >= self._hi if r.hi_open else arr > self._hi)
        if bad.any():
            i, j = np.argwhere(bad)[0]
            raise DecodeError(f"{path}[{i}][{j}]: out of range", f"{_short(float(arr[i, j]))} {_interval(r)}")
        return arr

    def pack(self, value: Any) -> bytes:
        """The wire bytes of an (n, width) array or list of points; raises (TypeError, ValueError)
        for anything else. Not checked: ``check`` does that on the bytes."""
        if isinstance(value, np.ndarray):
            arr = value
            if arr.dtype.kind not in "fiu":  # bools and objects are not coordinates
                raise TypeError(f"dtype {arr.dtype}")
        elif isinstance(value, (list, tuple)):
            if value and not all(type(p) in (tuple, list) for p in value):
                raise TypeError("points must be pairs")
            if any(type(c) is bool for p in value for c in p):
                raise TypeError("bool coordinate")
            arr = np.array(value, dtype=np.float64) if value else np.zeros((0, self.width))
        else:
            raise TypeError(type(value).__name__)
        if arr.ndim != 2 or arr.shape[1] != self.width:
            raise ValueError(f"shape {arr.shape}")
        return np.ascontiguousarray(arr, dtype=self._DTYPE).tobytes()

    def to_wire(self, value: Any) -> Any:
        try:
            return self.pack(value)
        except (TypeError, ValueError, OverflowError):
            return value  # left for check() to reject ("expected packed float64")


class _Dict(_Node):
    kind = "dict"  # for the fast path (bus_schemas.fastpath)
    def __init__(self, key: _Str, value: _Node, rule: Rule):
        self.key = key
        self.value = value
        self.rule = rule

    def check(self, value: Any, path: str) -> dict:
        if not isinstance(value, dict):
            raise DecodeError(f"{path}: expected map", f"got {_tname(value)}")
        _check_len(len(value), self.rule, path)
        out = {}
        for k, v in value.items():
            k = self.key.check(k, f"{path}.key")
            out[k] = self.value.check(v, f"{path}[{k!r}]")
        return out

    def to_wire(self, value: Any) -> Any:
        if not isinstance(value, Mapping):
            return value
        return {self.key.to_wire(k): self.value.to_wire(v) for k, v in value.items()}


class _Struct(_Node):
    """A message class: a map with exactly its fields."""
    kind = "struct"  # for the fast path (bus_schemas.fastpath)

    def __init__(self, cls: type):
        self.cls = cls
        self.name = cls.__name__
        self.fields: dict[str, _Node] = {}  # filled by _build_struct (allows recursion)
        self.checks = CHECKS.get(self.name, ())

    def check(self, value: Any, path: str) -> Any:
        if not isinstance(value, dict):
            raise DecodeError(f"{path}: expected map", f"got {_tname(value)}")
        return self.check_fields(value, path, ())

    def check_fields(self, value: dict, path: str, ignore: tuple[str, ...]) -> Any:
        out = {}
        for name, node in self.fields.items():
            if name not in value:
                raise DecodeError(f"{path}.{name}: missing")
            out[name] = node.check(value[name], f"{path}.{name}")
        if len(value) - len(ignore) != len(out):
            extra = [k for k in value if k not in self.fields and k not in ignore]
            if any(not isinstance(k, str) for k in extra):
                raise DecodeError(f"{path}: non-string key", _short([k for k in extra if not isinstance(k, str)]))
            raise DecodeError(f"{path}: unexpected field", _short(sorted(extra)))
        for field, problem, ok in self.checks:
            if not ok(out):
                raise DecodeError(f"{path}.{field}: {problem}", _short(out[field]))
        return self.cls(**out)

    def to_wire(self, value: Any) -> Any:
        if not isinstance(value, self.cls):
            return value  # check() will reject it ("expected map")
        return {name: node.to_wire(getattr(value, name)) for name, node in self.fields.items()}


# --- building specs from the dataclasses -----------------------------------------------------------
_STRUCTS: dict[type, _Struct] = {}


def _rule(cls_name: str, field: str, suffix: str) -> Rule:
    return RULES.get(f"{cls_name}.{field}{suffix}") or RULES.get(f"{field}{suffix}") or Rule()


def _build(hint: Any, cls_name: str, field: str, suffix: str = "") -> _Node:
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    where = f"{cls_name}.{field}{suffix}"
    if hint in _SCALARS:
        return _SCALARS[hint](_rule(cls_name, field, suffix))
    if hint is PackedXY:
        rule = _rule(cls_name, field, suffix)
        if rule.max_len is None:
            raise TypeError(f"{where}: packed points need a max_len rule in messages.RULES")
        return _Packed(rule, _rule(cls_name, field, suffix + "[][]"))
    if dataclasses.is_dataclass(hint):
        return _build_struct(hint)
    if origin in (typing.Union, types.UnionType):
        members = [a for a in args if a is not type(None)]
        if len(members) < len(args):  # X | None
            inner = members[0] if len(members) == 1 else typing.Union[tuple(members)]
            return _Optional(_build(inner, cls_name, field, suffix))
        if all(m in _SCALARS for m in members):
            return _Scalar(members, _rule(cls_name, field, suffix))
        raise TypeError(f"{where}: unsupported union {hint}")
    if origin is list:
        rule = _rule(cls_name, field, suffix)
        if rule.max_len is None:
            raise TypeError(f"{where}: a list needs a max_len rule in messages.RULES")
        return _List(_build(args[0], cls_name, field, suffix + "[]"), rule)
    if origin is tuple:
        if not args or Ellipsis in args:
            raise TypeError(f"{where}: only fixed-length tuples are supported")
        return _Tuple([_build(a, cls_name, field, suffix + "[]") for a in args])
    if origin is dict:
        rule = _rule(cls_name, field, suffix)
        if args[0] is not str:
            raise TypeError(f"{where}: map keys must be str")
        if rule.max_len is None:
            raise TypeError(f"{where}: a map needs a max_len rule in messages.RULES")
        key = _Str(_rule(cls_name, field, suffix + ".key"))
        return _Dict(key, _build(args[1], cls_name, field, suffix + "[]"), rule)
    raise TypeError(f"{where}: unsupported field type {hint!r}")


def _build_struct(cls: type) -> _Struct:
    if cls in _STRUCTS:
        return _STRUCTS[cls]
    node = _Struct(cls)
    _STRUCTS[cls] = node
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if f.name in _HEADER_KEYS:
            raise TypeError(f"{cls.__name__}.{f.name}: field name reserved for the header")
        node.fields[f.name] = _build(hints[f.name], cls.__name__, f.name)
    return node


for _cls in MESSAGE_TYPES:
    _build_struct(_cls)
_FAST = {cls: compile_struct(node) for cls, node in _STRUCTS.items()}  # after every struct is built
_FAST_ENC = {cls: compile_encoder(node) for cls, node in _STRUCTS.items()}
_EXACT_ENC = {cls: compile_encoder(node, exact=True) for cls, node in _STRUCTS.items()}

TYPES_BY_NAME: dict[str, type] = {cls.__name__: cls for cls in MESSAGE_TYPES}


# --- encode / decode -----------------------------------------------------------------------------
def encode(msg: Any, *, validate: bool = True, fast: bool = True) -> bytes:
    """Encode a message to msgpack bytes.

    numpy scalars and arrays are converted to plain Python values, ints in float fields to
    floats, tuples to lists. With ``validate`` (the default) the message is checked against the
    same spec ``decode`` uses; a violation raises ``EncodeError`` with the same ``reason``.
    ``validate=False`` exists for tests that need to put invalid messages on the wire;
    ``fast=False`` skips the compiled encoder (``bus_schemas.fastpath``; the tests compare the two).
    """
    spec = _STRUCTS.get(type(msg))
    if spec is None:
        raise TypeError(f"not a bus message: {type(msg).__name__}")
    wire, exact = None, False
    if validate and fast:  # plain values within their rules: checked and put on the wire in one pass
        try:
            wire, exact = _EXACT_ENC[spec.cls](msg), True  # ... and already in decoded form
        except Unfit:
            try:
                wire = _FAST_ENC[spec.cls](msg)
            except Unfit:
                pass
    if wire is None:
        wire = spec.to_wire(msg)
        if validate:
            try:
                _FAST[spec.cls](wire)
            except Unfit:  # the tree walk rejects it with the reason (or accepts it: fast path too strict)
                try:
                    spec.check(wire, spec.name)
                except DecodeError as e:
                    raise EncodeError(e.reason, e.detail) from None
    out = {"v": SCHEMA_VERSION, "type": spec.name}
    out.update(wire)
    try:
        data = msgpack.packb(out, use_bin_type=True)
    except (TypeError, ValueError, OverflowError) as e:
        raise EncodeError("payload: cannot pack", str(e)) from None
    if len(data) > MAX_PAYLOAD_BYTES:
        raise EncodeError("payload: too large", f"{len(data)} > {MAX_PAYLOAD_BYTES} bytes")
    if exact:
        _ENCODED.remember(data, msg)
    return data


class _Encoded:
    """The last ``size`` payloads this process encoded from messages already in decoded form, with
    those messages, so that ``decode`` of the very same bytes object (an in-process bus passes it
    on unchanged) returns the message instead of unpacking and building it again: the same value,
    type for type (``fastpath.compile_encoder``'s ``exact``), checked by the same rules when it was
    encoded. Bytes from anywhere else (a socket, a copy, a corrupted payload) are other objects and
    are decoded in full. Messages are immutable and no receiver changes their lists. Holding each
    payload keeps its ``id`` from being reused while it is here. In-process runs spent 9-11 % (MPC)
    and 25-29 % (ACAS Xu) of their time in the codec, about half of it decoding."""

    def __init__(self, size: int = 256):
        self._lock = threading.Lock()
        self._size = size
        self._by_id: dict[int, tuple[bytes, Any]] = {}

    def remember(self, data: bytes, msg: Any) -> None:
        with self._lock:
            by_id = self._by_id
            by_id[id(data)] = (data, msg)
            if len(by_id) > self._size:  # dicts keep insertion order: drop the oldest
                del by_id[next(iter(by_id))]

    def get(self, data: Any) -> Any | None:
        entry = self._by_id.get(id(data))
        return entry[1] if entry is not None and entry[0] is data else None


_ENCODED = _Encoded()


class _DuplicateKey(Exception):
    pass


def _pairs_to_dict(pairs: list[tuple[Any, Any]]) -> dict:
    d = dict(pairs)
    if len(d) != len(pairs):
        raise _DuplicateKey()
    return d


def decode(data: bytes | bytearray | memoryview, expected: type[T] | None = None) -> T:
    """Decode and validate a payload; return the message, or raise ``DecodeError``.

    ``expected``: the message class the caller accepts (any class in MESSAGE_TYPES otherwise).
    Nothing but ``DecodeError`` escapes for any payload (``TypeError`` only for a bad ``expected``).
    The payload of a message this process encoded moments ago is that message (``_Encoded``).
    """
    if type(data) is bytes:
        m = _ENCODED.get(data)
        if m is not None and (expected is None or type(m) is expected):
            return m
    return _decode(data, expected, fast=True)


def _decode(data, expected, fast: bool):
    """``decode``; ``fast=False`` skips the compiled fast path (the tests compare the two)."""
    if expected is not None and expected not in _STRUCTS:
        raise TypeError(f"expected must be a bus message class, not {expected!r}")
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise DecodeError("payload: expected bytes", f"got {_tname(data)}")
    size = data.nbytes if isinstance(data, memoryview) else len(data)
    if size > MAX_PAYLOAD_BYTES:
        raise DecodeError("payload: too large", f"{size} > {MAX_PAYLOAD_BYTES} bytes")
    if size == 0:
        raise DecodeError("payload: empty")
    try:
        obj = msgpack.unpackb(
            data,
            raw=False,
            strict_map_key=True,
            use_list=True,
            object_pairs_hook=_pairs_to_dict,
        )
    except _DuplicateKey:
        raise DecodeError("payload: duplicate map key") from None
    except msgpack.ExtraData:
        raise DecodeError("payload: trailing bytes") from None
    except Exception as e:  # truncated, malformed, bad UTF-8, too deep, ...: all a bad payload
        raise DecodeError("payload: malformed msgpack", f"{type(e).__name__}: {_short(str(e))}") from None

    if not isinstance(obj, dict):
        raise DecodeError("payload: not a map", f"got {_tname(obj)}")
    if "v" not in obj:
        raise DecodeError("v: missing")
    v = obj["v"]
    if isinstance(v, bool) or not isinstance(v, int):
        raise DecodeError("v: expected int", f"got {_tname(v)}")
    if v != SCHEMA_VERSION:
        raise DecodeError("v: unsupported version", f"{v}, this build speaks {SCHEMA_VERSION}")
    if "type" not in obj:
        raise DecodeError("type: missing")
    name = obj["type"]
    if not isinstance(name, str):
        raise DecodeError("type: expected str", f"got {_tname(name)}")
    cls = TYPES_BY_NAME.get(name)
    if cls is None:
        raise DecodeError("type: unknown message type", _short(name))
    if expected is not None and cls is not expected:
        raise DecodeError(f"type: expected {expected.__name__}", f"got {name}")
    if fast:
        try:
            return _FAST[cls](obj, len(_HEADER_KEYS))
        except Unfit:  # the tree walk names the problem (or accepts what the fast path would not)
            pass
    return _STRUCTS[cls].check_fields(obj, name, _HEADER_KEYS)


# --- receiving safely --------------------------------------------------------------------------
_INDEX = re.compile(r"\[[^\]]*\]")


class DecodeStats:
    """Thread-safe counts of accepted messages and of rejections by reason.

    List indices and map keys in reasons are folded ("Intent.route[3].x" counts as
    "Intent.route[].x"), so the number of distinct reasons stays small.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.accepted = 0
        self.rejected: dict[str, int] = {}

    @staticmethod
    def key(reason: str) -> str:
        return _INDEX.sub("[]", reason)

    def record_ok(self) -> None:
        with self._lock:
            self.accepted += 1

    def record(self, error: SchemaError | str) -> int:
        """Count one rejection; return how many times its (folded) reason has been seen."""
        reason = error.reason if isinstance(error, SchemaError) else str(error)
        key = self.key(reason)
        with self._lock:
            n = self.rejected.get(key, 0) + 1
            self.rejected[key] = n
            return n

    @property
    def total_rejected(self) -> int:
        with self._lock:
            return sum(self.rejected.values())

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self.rejected)

    def __getitem__(self, reason: str) -> int:
        with self._lock:
            return self.rejected.get(self.key(reason), 0)

    def __repr__(self) -> str:
        return f"DecodeStats(accepted={self.accepted}, rejected={self.snapshot()})"


LOG_FIRST_N = 5  # per reason; after that every LOG_EVERY-th occurrence is logged
LOG_EVERY = 1000
INTERNAL_ERROR = "codec: internal error"


def safe_decode(
    data: Any,
    expected: type[T] | None = None,
    stats: DecodeStats | None = None,
    log: logging.Logger | Callable[[str], None] | None = None,
    *,
    key: str | None = None,
) -> T | None:
    """Decode like ``decode`` but return None on rejection, after counting and logging it.

    ``log`` is a Logger (warning level) or any callable taking a string; the module logger is used
    when None. Logging is rate-limited per reason (the first LOG_FIRST_N, then every LOG_EVERY-th),
    so a flood of bad messages cannot flood the log; ``stats`` has the exact counts. ``key`` (the key
    expression it arrived on) is only used in the log line. As a last line of defence, any
    unexpected exception from the decoder is also counted (as INTERNAL_ERROR), logged and
    swallowed.
    """
    if expected is not None and expected not in _STRUCTS:
        raise TypeError(f"expected must be a bus message class, not {expected!r}")
    stats = stats if stats is not None else _DEFAULT_STATS
    try:
        msg = decode(data, expected)
    except DecodeError as e:
        n = stats.record(e)
        if n <= LOG_FIRST_N or n % LOG_EVERY == 0:
            where = f" on {key}" if key else ""
            _emit(log, f"rejected message{where}: {e} [{n}x]")
        return None
    except Exception as e:  # a codec bug must not take the receiver down either
        n = stats.record(INTERNAL_ERROR)
        if n <= LOG_FIRST_N or n % LOG_EVERY == 0:
            _log.exception("decoder failed unexpectedly")
            if log is not None and log is not _log:
                _emit(log, f"decoder failed unexpectedly: {type(e).__name__}: {e} [{n}x]")
        return None
    stats.record_ok()
    return msg


_DEFAULT_STATS = DecodeStats()


def _emit(log: logging.Logger | Callable[[str], None] | None, text: str) -> None:
    if log is None:
        _log.warning("%s", text)
    elif isinstance(log, logging.Logger):
        log.warning("%s", text)
    else:
        log(text)
