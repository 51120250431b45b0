"""The codec's fast path: each message's spec compiled once, at import, to one Python function.

``codec`` validates by walking a tree of spec nodes, which names the failing field exactly but
costs a method call, a path string and several rule lookups per field: ~20 us for a Command and
~100 us for a Percept on these machines, most of an agent's bus time. The compiled function does
the same checks inline, with the rule values as constants, and builds the message. It never
explains a rejection: on the first value it cannot accept it raises ``Unfit`` and the caller runs
the tree walk, which either rejects with the precise reason or accepts (for instance an int sent in
a float field, which the tree converts). So the fast path may only accept what the tree accepts,
and must return the same value (``tests/test_codec_fuzz.py`` checks both on every fuzz case).

This module knows the nodes only by their ``kind`` attribute and rule fields; ``codec`` owns them.
"""
from __future__ import annotations

import math
from typing import Any, Callable

INF = math.inf


try:  # numpy float64 values, converted exactly (optional: bus_schemas needs numpy only for this)
    from numpy import dtype as _dtype, float64 as _F64, ndarray as _NDARRAY
    _F64_DTYPE = _dtype(_F64)
except ImportError:  # pragma: no cover
    class _F64:  # matches nothing
        pass
    _NDARRAY = _F64_DTYPE = _F64


class Unfit(Exception):
    """The fast path cannot accept this value: let the tree walk decide (and explain)."""


def _scalar_test(node, v: str, ns: dict, uid: str) -> str | None:
    """A boolean expression that is true iff the tree would accept ``v`` unchanged; None if the
    node is not a plain scalar."""
    kind, r = node.kind, getattr(node, "rule", None)
    if kind == "float" or kind == "int":
        lo = "-INF" if r.lo is None else repr(r.lo)  # int and float compare exactly in Python
        hi = "INF" if r.hi is None else repr(r.hi)
        lo_op = "<" if (r.lo is None or r.lo_open) else "<="
        hi_op = "<" if (r.hi is None or r.hi_open) else "<="
        if kind == "int" and r.lo is None and r.hi is None:
            return f"type({v}) is int"
        # NaN fails every comparison, so non-finite floats always go to the tree
        return f"(type({v}) is {kind} and {lo} {lo_op} {v} {hi_op} {hi})"
    if kind == "bool":
        return f"type({v}) is bool"
    if kind == "str":
        parts = [f"type({v}) is str"]
        if r.choices is not None:
            ns[f"CH{uid}"] = r.choices
            return f"(type({v}) is str and {v} in CH{uid})"
        if r.max_len is not None:
            parts.append(f"len({v}) <= {r.max_len}")
        if r.min_len:
            parts.append(f"len({v}) >= {r.min_len}")
        if node.regex is not None:
            ns[f"RX{uid}"] = node.regex.fullmatch
            parts.append(f"RX{uid}({v}) is not None")
        return "(" + " and ".join(parts) + ")"
    return None


def _list_of(elem: Callable[[Any], Any], lo: int, hi: int) -> Callable[[Any], list]:
    """A list of lo..hi elements, each through ``elem`` (decoding or encoding)."""
    def items(v):
        if type(v) is not list or not lo <= len(v) <= hi:
            raise Unfit
        return [elem(x) for x in v]
    return items


def compile_node(node) -> Callable[[Any], Any]:
    """A function value -> decoded value, or raise Unfit (any exception means Unfit)."""
    kind = node.kind
    if kind == "struct":
        return compile_struct(node)
    ns: dict = {"Unfit": Unfit, "INF": INF}
    test = _scalar_test(node, "v", ns, "0")
    if test is not None:
        src = f"def f(v):\n    if {test}:\n        return v\n    raise Unfit\n"
        exec(src, ns)
        return ns["f"]
    if kind == "optional":
        inner = compile_node(node.inner)
        return lambda v: None if v is None else inner(v)
    if kind == "packed":  # packed points: the node's own check is already one bulk pass
        return lambda v: node.check(v, "")
    if kind == "list":
        rule = node.rule
        lo, hi = rule.min_len, rule.max_len
        return _list_of(compile_node(node.elem), lo, hi)
    if kind == "tuple":
        fns = [compile_node(n) for n in node.items]
        n = len(fns)

        def tup(v):
            if type(v) is not list or len(v) != n:
                raise Unfit
            return tuple(f(x) for f, x in zip(fns, v))
        return tup
    if kind == "dict":
        key, val, rule = compile_node(node.key), compile_node(node.value), node.rule
        lo, hi = rule.min_len, rule.max_len

        def dic(v):
            if type(v) is not dict or not lo <= len(v) <= hi:
                raise Unfit
            return {key(k): val(x) for k, x in v.items()}
        return dic
    # a scalar union (AgentConfig.settings): rare, left to the tree
    def tree(v):
        raise Unfit
    return tree


def compile_struct(node) -> Callable[..., Any]:
    """``f(d, n_extra=0)``: the message built from map ``d`` (with ``n_extra`` header keys), or
    raise Unfit. Compiled once per struct and cached on the node."""
    cached = getattr(node, "_fast", None)
    if cached is not None:
        return cached
    ns: dict = {"Unfit": Unfit, "INF": INF, "CLS": node.cls}
    names = list(node.fields)
    lines = ["def f(d, n_extra=0):",
             f"    if type(d) is not dict or len(d) != {len(names)} + n_extra:",
             "        raise Unfit"]
    for i, (name, sub) in enumerate(node.fields.items()):
        v = f"x{i}"
        lines.append(f"    {v} = d[{name!r}]")
        test = _scalar_test(sub, v, ns, str(i))
        if test is not None:
            lines += [f"    if not {test}:", "        raise Unfit"]
        elif sub.kind == "optional" and _scalar_test(sub.inner, v, ns, str(i)) is not None:
            lines += [f"    if {v} is not None and not {_scalar_test(sub.inner, v, ns, str(i))}:",
                      "        raise Unfit"]
        else:
            ns[f"F{i}"] = compile_node(sub)
            lines.append(f"    {v} = F{i}({v})")
    args = ", ".join(f"x{i}" for i in range(len(names)))
    if node.checks:
        ns["CHECKS"] = [ok for _, _, ok in node.checks]
        fields = ", ".join(f"{n!r}: x{i}" for i, n in enumerate(names))
        lines += [f"    out = {{{fields}}}", "    for ok in CHECKS:", "        if not ok(out):",
                  "            raise Unfit"]
    lines.append(f"    return CLS({args})")
    exec("\n".join(lines) + "\n", ns)
    f = ns["f"]

    def guarded(d, n_extra=0, _f=f):  # a missing field or an odd value type is Unfit too
        try:
            return _f(d, n_extra)
        except Unfit:
            raise
        except Exception:
            raise Unfit from None
    node._fast = guarded
    return guarded


# --- encoding ------------------------------------------------------------------------------------
def compile_encoder_node(node, exact: bool = False) -> Callable[[Any], Any]:
    """A function field value -> wire value for a value the tree would put on the wire unchanged
    (plain Python types, exactly the field's), with the decode checks inline; Unfit otherwise.
    ``exact``: only a value already in the form ``decode`` gives (``compile_encoder``)."""
    kind = node.kind
    if kind == "struct":
        return compile_encoder(node, exact)
    ns: dict = {"Unfit": Unfit, "INF": INF, "F64": _F64}
    test = _scalar_test(node, "v", ns, "0")
    if test is not None:
        conv = "    if type(v) is F64:\n        v = float(v)\n" if kind == "float" and not exact else ""
        exec(f"def f(v):\n{conv}    if {test}:\n        return v\n    raise Unfit\n", ns)
        return ns["f"]
    if kind == "optional":
        inner = compile_encoder_node(node.inner, exact)
        return lambda v: None if v is None else inner(v)
    if kind == "packed":
        def packed(v):
            if exact and not _decoded_points(v, node.width):
                raise Unfit
            w = node.pack(v)
            node.check(w, "")
            return w
        return packed
    if kind == "list":
        lo, hi = node.rule.min_len, node.rule.max_len
        return _list_of(compile_encoder_node(node.elem, exact), lo, hi)

    def tree(v):  # tuples, maps, scalar unions (AgentConfig.settings): rare messages, left to the tree
        raise Unfit
    return tree


def _decoded_points(v, width: int) -> bool:
    """Whether ``v`` has the form a packed field decodes to: a read-only, C-contiguous float64
    array of shape (n, width)."""
    return (type(v) is _NDARRAY and v.dtype == _F64_DTYPE and v.ndim == 2 and v.shape[1] == width
            and v.flags.c_contiguous and not v.flags.writeable)


def compile_encoder(node, exact: bool = False) -> Callable[[Any], dict]:
    """``e(msg)``: the wire map of a message of exactly ``node.cls`` (header not included), checked
    as ``compile_struct`` checks a decoded one, without building the message again; Unfit for
    anything else (a subclass, a numpy value, an int in a float field, a value out of its rules),
    and the caller takes the tree's path, which converts or rejects with the reason.

    ``exact``: Unfit also for a value that is valid but not in the form ``decode`` would give
    (a numpy float64 in a float field, a plan's points as a list or a writeable array), so a
    message it accepts equals, type for type, what a receiver decodes from its bytes (the codec
    hands such a message to a receiver in the same process: ``codec.encode``)."""
    attr = "_fast_enc_exact" if exact else "_fast_enc"
    cached = getattr(node, attr, None)
    if cached is not None:
        return cached
    ns: dict = {"Unfit": Unfit, "INF": INF, "CLS": node.cls, "F64": _F64}
    names = list(node.fields)
    lines = ["def e(m):", "    if type(m) is not CLS:", "        raise Unfit"]
    for i, (name, sub) in enumerate(node.fields.items()):
        v = f"x{i}"
        lines.append(f"    {v} = m.{name}")
        if sub.kind == "float" and not exact:  # numpy's float64 (the world's arithmetic) goes on the wire as a float
            lines += [f"    if type({v}) is F64:", f"        {v} = float({v})"]
        test = _scalar_test(sub, v, ns, str(i))
        if test is not None:
            lines += [f"    if not {test}:", "        raise Unfit"]
            lines.append(f"    w{i} = {v}")
        elif sub.kind == "optional" and _scalar_test(sub.inner, v, ns, str(i)) is not None:
            lines += [f"    if {v} is not None and not {_scalar_test(sub.inner, v, ns, str(i))}:",
                      "        raise Unfit"]
            lines.append(f"    w{i} = {v}")
        else:
            ns[f"F{i}"] = compile_encoder_node(sub, exact)
            lines.append(f"    w{i} = F{i}({v})")
    if node.checks:  # the cross-field checks see the message's own values, as after a decode
        ns["CHECKS"] = [ok for _, _, ok in node.checks]
        fields = ", ".join(f"{n!r}: x{i}" for i, n in enumerate(names))
        lines += [f"    vals = {{{fields}}}", "    for ok in CHECKS:", "        if not ok(vals):",
                  "            raise Unfit"]
    lines.append("    return {" + ", ".join(f"{n!r}: w{i}" for i, n in enumerate(names)) + "}")
    exec("\n".join(lines) + "\n", ns)
    e = ns["e"]

    def guarded(m, _e=e):
        try:
            return _e(m)
        except Unfit:
            raise
        except Exception:
            raise Unfit from None
    setattr(node, attr, guarded)
    return guarded
