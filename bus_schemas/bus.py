"""The bus interface, and an in-process implementation of it.

``Bus`` is deliberately minimal so that it maps 1:1 onto a Zenoh session:

    Bus.publish(key, payload)          -> zenoh.Session.put(key, payload)
    Bus.subscribe(key_expr, callback)  -> zenoh.Session.declare_subscriber(key_expr, handler)
                                          with handler = lambda s: callback(str(s.key_expr),
                                                                            s.payload.to_bytes())
    Subscription.undeclare()           -> zenoh.Subscriber.undeclare()
    Bus.close()                        -> zenoh.Session.close()

Payloads are opaque bytes (encode/decode them with ``bus_schemas.codec``); keys come from
``bus_schemas.keys``.

Key expressions follow Zenoh: '/'-separated non-empty chunks; a chunk ``*`` matches exactly one
chunk, a chunk ``**`` matches zero or more chunks (``a/**`` matches ``a``). Expressions must be in
Zenoh's canonical form (no ``**/**``, write ``*/**`` rather than ``**/*``); the characters
``#``, ``?`` and ``$`` are not allowed, and published keys must be concrete (no wildcards).
"""
from __future__ import annotations

import functools
import logging
import threading
from collections import deque
from collections.abc import Callable
from typing import Protocol, runtime_checkable

__all__ = [
    "Callback",
    "Subscription",
    "Bus",
    "InMemoryBus",
    "validate_key_expr",
    "key_expr_matches",
]

_log = logging.getLogger(__name__)

Callback = Callable[[str, bytes], None]  # (key, payload)


@runtime_checkable
class Subscription(Protocol):
    def undeclare(self) -> None:
        """Stop delivery to this subscription. Idempotent."""


@runtime_checkable
class Bus(Protocol):
    def publish(self, key: str, payload: bytes) -> None:
        """Send ``payload`` to every subscription whose key expression matches ``key``."""

    def subscribe(self, key_expr: str, callback: Callback, *, inline: bool = False) -> Subscription:
        """Call ``callback(key, payload)`` for every message published on a matching key.

        ``inline``: a cheap callback (a decode, a dict update; never a wait or a solve) that the
        transport may run on its receive thread instead of handing it to its dispatcher: one
        thread hand-off less per message. Order is kept among one link's inline subscriptions,
        not against the dispatched ones (``zenoh_bus``). The in-memory bus is synchronous anyway."""

    def close(self) -> None:
        """Undeclare all subscriptions and release the bus. Idempotent."""


# --- key expressions -----------------------------------------------------------------------------
_FORBIDDEN = frozenset("#?$")


def validate_key_expr(key_expr: str, *, concrete: bool = False) -> tuple[str, ...]:
    """Check a key expression (``concrete``: no wildcards allowed); return its chunks."""
    if not isinstance(key_expr, str) or not key_expr:
        raise ValueError(f"invalid key expression {key_expr!r}: must be a non-empty str")
    if _FORBIDDEN.intersection(key_expr):
        raise ValueError(f"invalid key expression {key_expr!r}: '#', '?' and '$' are not allowed")
    chunks = tuple(key_expr.split("/"))
    for i, c in enumerate(chunks):
        if not c:
            raise ValueError(f"invalid key expression {key_expr!r}: empty chunk")
        if "*" in c:
            if concrete:
                raise ValueError(f"invalid key {key_expr!r}: wildcards are not allowed in a published key")
            if c not in ("*", "**"):
                raise ValueError(f"invalid key expression {key_expr!r}: '*' must be a whole chunk")
            if c == "**" and i + 1 < len(chunks) and chunks[i + 1] in ("*", "**"):
                canon = "**" if chunks[i + 1] == "**" else "*/**"
                raise ValueError(
                    f"invalid key expression {key_expr!r}: not canonical (write {canon!r}"
                    f" instead of '**/{chunks[i + 1]}')"
                )
    return chunks


@functools.lru_cache(maxsize=4096)
def _published_key(key: str) -> tuple[str, ...]:
    """``validate_key_expr(key, concrete=True)``, once per key: the same keys are published every
    tick (an invalid one raises, and is not cached)."""
    return validate_key_expr(key, concrete=True)


def _matches(expr: tuple[str, ...], key: tuple[str, ...]) -> bool:
    # Dynamic programming over (expr chunk, key chunk): reach[j] = expr[:i] can match key[:j].
    reach = [True] + [False] * len(key)
    for e in expr:
        if e == "**":  # zero or more chunks: once reachable, everything after is reachable
            for j in range(1, len(reach)):
                reach[j] = reach[j] or reach[j - 1]
        else:
            for j in range(len(reach) - 1, 0, -1):
                reach[j] = reach[j - 1] and (e == "*" or e == key[j - 1])
            reach[0] = False
    return reach[-1]


def key_expr_matches(key_expr: str, key: str) -> bool:
    """Whether the concrete ``key`` is included in ``key_expr``."""
    return _matches(validate_key_expr(key_expr), validate_key_expr(key, concrete=True))


# --- in-process bus ------------------------------------------------------------------------------
class _MemorySubscription:
    def __init__(self, bus: InMemoryBus, key_expr: str, chunks: tuple[str, ...], callback: Callback):
        self.key_expr = key_expr
        self.chunks = chunks
        self.callback = callback
        self._bus = bus
        self.active = True

    def undeclare(self) -> None:
        if self.active:
            self.active = False
            self._bus._remove(self)

    def __repr__(self) -> str:
        return f"<Subscription {self.key_expr!r}{'' if self.active else ' (undeclared)'}>"


class InMemoryBus:
    """A synchronous in-process ``Bus``.

    ``publish`` delivers to the matching subscriptions before it returns, in the order they were
    declared. Messages are delivered in publish order, to every subscriber: a publish made from
    inside a callback (or from another thread while a delivery is running) is queued and
    delivered as soon as the current message has reached all its subscribers, before the
    outermost ``publish`` returns. A callback that raises is logged (and counted in
    ``callback_errors``) and does not stop delivery to the others.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._subs: list[_MemorySubscription] = []
        self._route: dict[str, list[_MemorySubscription]] = {}  # key -> matching subscriptions, in order
        self._queue: deque[tuple[str, tuple[str, ...], bytes]] = deque()
        self._delivering = False
        self._closed = False
        self.callback_errors = 0
        self.published = 0

    def publish(self, key: str, payload: bytes) -> None:
        chunks = _published_key(key) if isinstance(key, str) else validate_key_expr(key, concrete=True)
        if not isinstance(payload, (bytes, bytearray, memoryview)):
            raise TypeError(f"payload must be bytes, not {type(payload).__name__}")
        with self._lock:
            if self._closed:
                raise RuntimeError("bus is closed")
            self._queue.append((key, chunks, bytes(payload)))
            self.published += 1
            if self._delivering:
                return  # the running delivery loop picks it up, in order
            self._delivering = True
        self._drain()

    def _drain(self) -> None:
        try:
            while True:
                with self._lock:
                    if not self._queue:
                        self._delivering = False
                        return
                    key, chunks, payload = self._queue.popleft()
                    subs = self._route.get(key)
                    if subs is None:  # keys repeat every tick: match each key once per subscription set
                        subs = self._route[key] = [s for s in self._subs if _matches(s.chunks, chunks)]
                for sub in subs:
                    if not sub.active:
                        continue
                    try:
                        sub.callback(key, payload)
                    except Exception:
                        self.callback_errors += 1
                        _log.exception("subscriber %r raised on %r; continuing", sub.key_expr, key)
        except BaseException:
            with self._lock:  # e.g. KeyboardInterrupt: leave the rest queued for the next publish
                self._delivering = False
            raise

    def subscribe(self, key_expr: str, callback: Callback, *, inline: bool = False) -> _MemorySubscription:
        chunks = validate_key_expr(key_expr)
        if not callable(callback):
            raise TypeError("callback must be callable")
        sub = _MemorySubscription(self, key_expr, chunks, callback)
        with self._lock:
            if self._closed:
                raise RuntimeError("bus is closed")
            self._subs.append(sub)
            self._route = {}
        return sub

    def _remove(self, sub: _MemorySubscription) -> None:
        with self._lock:
            try:
                self._subs.remove(sub)
            except ValueError:
                pass
            self._route = {}

    def close(self) -> None:
        with self._lock:
            subs, self._subs = self._subs, []
            self._route = {}
            self._closed = True
            self._queue.clear()
        for sub in subs:
            sub.active = False

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> InMemoryBus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
