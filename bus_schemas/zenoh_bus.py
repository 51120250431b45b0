"""The ``Bus`` interface over a Zenoh session, plus liveliness tokens (zenoh-python 1.x).

Mapping (see ``bus_schemas.bus``)::

    ZenohBus.publish(key, payload)         -> Publisher.put(payload)   (one publisher per key, cached)
    ZenohBus.subscribe(key_expr, cb)       -> Session.declare_subscriber(key_expr, handler)
                                              handler(sample) = cb(str(sample.key_expr),
                                                                   sample.payload.to_bytes())
    ZenohBus.declare_token(key)            -> Session.liveliness().declare_token(key)
    ZenohBus.subscribe_liveliness(expr, cb)-> Session.liveliness().declare_subscriber(expr, handler,
                                              history=True); cb(key, alive) with alive = PUT
    ZenohBus.close()                       -> undeclare everything, Session.close()

Payloads stay opaque bytes: decoding (``codec.safe_decode``) is done by the nodes, so a corrupt
message is counted and logged by whoever receives it and never crashes the transport.

Callbacks run on Zenoh's own threads. A callback that raises is logged and counted in
``callback_errors`` (as on ``InMemoryBus``). A callback must return quickly: a node that has slow
work to do (an MPC solve) hands it to a worker thread (see ``agent.main``).

All publishers use the same priority, reliable delivery and ``CongestionControl.BLOCK``: Zenoh then
delivers the messages one session publishes to one subscriber in publication order, and never
drops one because a queue is full (the lock-step clock relies on both).

Configuration (``zenoh_config``): ``mode`` is ``"router"``, ``"peer"`` or ``"client"``;
``listen`` / ``connect`` are lists of endpoints such as ``"tcp/0.0.0.0:7447"`` and
``"tcp/10.0.0.1:7447"``. Multicast scouting (and gossip) are always off: a session only ever talks
to the endpoints it is given. The link lease is short (1 s by default), so a peer that vanishes
without closing its connection is declared dead, and its liveliness tokens dropped, within about a
second; a process that dies closes its TCP connection and is seen at once.
"""
from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable, Iterable

import zenoh

from .bus import Callback, validate_key_expr

__all__ = ["DEFAULT_PORT", "ZenohBus", "zenoh_config", "LivelinessCallback"]

DEFAULT_PORT = 7447
MODES = ("router", "peer", "client")
LivelinessCallback = Callable[[str, bool], None]  # (token key, alive)

_log = logging.getLogger(__name__)
_zenoh_log_initialised = False


def zenoh_config(mode: str = "client", listen: Iterable[str] = (), connect: Iterable[str] = (), *,
                 lease_ms: int = 1000, connect_timeout_ms: int = 1000) -> zenoh.Config:
    """A Zenoh configuration: ``mode``, endpoints, no scouting, a short lease."""
    if mode not in MODES:
        raise ValueError(f"zenoh mode must be one of {', '.join(MODES)}, got {mode!r}")
    listen, connect = list(listen), list(connect)
    for ep in listen + connect:
        if not isinstance(ep, str) or "/" not in ep:
            raise ValueError(f"invalid zenoh endpoint {ep!r}: expected e.g. tcp/HOST:PORT")
    cfg: dict = {
        "mode": mode,
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"tx": {"lease": int(lease_ms), "keep_alive": 4}}},
        # no admin space, no timestamping: nothing beyond what the nodes publish
    }
    if listen:
        cfg["listen"] = {"endpoints": listen}
    elif mode != "router":
        cfg["listen"] = {"endpoints": []}
    if connect:
        cfg["connect"] = {"endpoints": connect, "timeout_ms": int(connect_timeout_ms)}
    return zenoh.Config.from_json5(json.dumps(cfg))


def _init_zenoh_log() -> None:
    global _zenoh_log_initialised
    if not _zenoh_log_initialised:
        zenoh.init_log_from_env_or("error")  # RUST_LOG overrides
        _zenoh_log_initialised = True


class _Handle:
    """An undeclarable Zenoh entity (subscriber, token), removed from its bus when undeclared."""

    def __init__(self, bus: ZenohBus, entity, what: str):
        self._bus, self._entity, self.what = bus, entity, what
        self.active = True

    def undeclare(self) -> None:
        if not self.active:
            return
        self.active = False
        self._bus._forget(self)
        try:
            self._entity.undeclare()
        except Exception:  # session already closed: nothing left to undeclare
            pass

    def __repr__(self) -> str:
        return f"<{self.what}{'' if self.active else ' (undeclared)'}>"


class ZenohBus:
    """A ``Bus`` on a Zenoh session (owned by the bus unless ``session`` is given)."""

    def __init__(self, session: zenoh.Session | None = None, *, mode: str = "client",
                 listen: Iterable[str] = (), connect: Iterable[str] = (), lease_ms: int = 1000,
                 open_timeout_s: float = 30.0):
        _init_zenoh_log()
        self._owns = session is None
        self.session = session if session is not None else self._open(
            zenoh_config(mode, listen, connect, lease_ms=lease_ms), bool(list(connect)), open_timeout_s)
        self.mode = mode
        self._lock = threading.Lock()
        self._handles: list[_Handle] = []
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._closed = False
        self.callback_errors = 0
        self.published = 0

    @staticmethod
    def _open(cfg: zenoh.Config, connecting: bool, timeout_s: float) -> zenoh.Session:
        """Open a session; while the endpoints to connect to are not up yet, retry until timeout."""
        t_end = time.monotonic() + timeout_s
        while True:
            try:
                return zenoh.open(cfg)
            except zenoh.ZError as err:
                if not connecting or time.monotonic() >= t_end:
                    raise ConnectionError(f"cannot open zenoh session: {err}") from None
                _log.info("zenoh: not connected yet (%s); retrying", str(err).split(" at ")[0])
                time.sleep(0.5)

    # -- Bus -------------------------------------------------------------------------------------
    def publish(self, key: str, payload: bytes) -> None:
        if not isinstance(payload, (bytes, bytearray, memoryview)):
            raise TypeError(f"payload must be bytes, not {type(payload).__name__}")
        with self._lock:
            if self._closed:
                raise RuntimeError("bus is closed")
            pub = self._publishers.get(key)
            if pub is None:
                validate_key_expr(key, concrete=True)
                pub = self.session.declare_publisher(
                    key, congestion_control=zenoh.CongestionControl.BLOCK,
                    reliability=zenoh.Reliability.RELIABLE)
                self._publishers[key] = pub
            self.published += 1
        pub.put(bytes(payload))

    def subscribe(self, key_expr: str, callback: Callback) -> _Handle:
        validate_key_expr(key_expr)
        if not callable(callback):
            raise TypeError("callback must be callable")

        def handler(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            try:
                callback(key, sample.payload.to_bytes())
            except Exception:
                self.callback_errors += 1
                _log.exception("subscriber %r raised on %r; continuing", key_expr, key)

        return self._declare(lambda: self.session.declare_subscriber(key_expr, handler),
                             f"Subscription {key_expr!r}")

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            handles, self._handles = self._handles, []
            pubs, self._publishers = list(self._publishers.values()), {}
        for h in handles:
            h.active = False
            try:
                h._entity.undeclare()
            except Exception:
                pass
        for p in pubs:
            try:
                p.undeclare()
            except Exception:
                pass
        if self._owns:
            try:
                self.session.close()
            except Exception:  # pragma: no cover - closing twice or after a failure
                pass

    @property
    def closed(self) -> bool:
        return self._closed

    # -- liveliness ------------------------------------------------------------------------------
    def declare_token(self, key: str) -> _Handle:
        """Declare a liveliness token; it disappears when undeclared or when this process dies."""
        validate_key_expr(key, concrete=True)
        return self._declare(lambda: self.session.liveliness().declare_token(key), f"Token {key!r}")

    def subscribe_liveliness(self, key_expr: str, callback: LivelinessCallback,
                             history: bool = True) -> _Handle:
        """``callback(key, alive)`` whenever a matching token appears (True) or goes (False).

        With ``history`` the tokens already alive are reported at once, as appearances.
        """
        validate_key_expr(key_expr)

        def handler(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            try:
                callback(key, sample.kind == zenoh.SampleKind.PUT)
            except Exception:
                self.callback_errors += 1
                _log.exception("liveliness subscriber %r raised on %r; continuing", key_expr, key)

        return self._declare(
            lambda: self.session.liveliness().declare_subscriber(key_expr, handler, history=history),
            f"Liveliness {key_expr!r}")

    # -- internals -------------------------------------------------------------------------------
    def _declare(self, make, what: str) -> _Handle:
        with self._lock:
            if self._closed:
                raise RuntimeError("bus is closed")
        h = _Handle(self, make(), what)
        with self._lock:
            closed = self._closed
            if not closed:
                self._handles.append(h)
        if closed:
            h.undeclare()
            raise RuntimeError("bus is closed")
        return h

    def _forget(self, h: _Handle) -> None:
        with self._lock:
            try:
                self._handles.remove(h)
            except ValueError:
                pass

    def __enter__(self) -> ZenohBus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
