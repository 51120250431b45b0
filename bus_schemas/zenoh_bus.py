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

Ordering. zenoh-python normally runs each subscriber's callbacks on a thread of its own, so two
messages on different keys can reach their callbacks in either order, even when one session put
them one after the other on one link (measured: about half of obs/state pairs swapped). This bus
restores the ``InMemoryBus`` guarantee: every subscriber (data and liveliness) is declared with a
direct handler (``zenoh.handlers.Callback(..., indirect=False)``) that only appends the sample to
one queue per bus, and a single dispatcher thread calls the callbacks, one at a time, in the order
Zenoh received the samples. So messages from one publishing session over one link are seen in
publication order across all keys, and Zenoh's network threads never wait for user code. A
callback that raises is logged and counted in ``callback_errors`` (as on ``InMemoryBus``). A slow
callback delays the ones after it: a node with slow work (an MPC solve) hands it to a worker
thread (see ``agent.main``).

Inline subscriptions (``subscribe(..., inline=True)``) skip the dispatcher: the callback runs on
Zenoh's receive thread as the sample arrives, one thread hand-off (a wake-up and a GIL transfer)
less per message, which is most of a small message's cost on a loaded 2-core machine. Meant for
cheap callbacks that only decode and record (the world's commands and intents, an agent's
percept, which it hands to its worker). Samples of one link reach its inline callbacks in the
order they were published; against dispatched subscriptions there is no order, and an inline
subscription has no backlog to bound (it holds nothing).

Pulled subscriptions (``subscribe_pull``) run no Python on Zenoh's threads at all: Zenoh keeps the
samples in a bounded ring (the oldest dropped first) and the caller takes them when it wants them
(``drain``; a drain that finds the ring full is counted in ``dropped``, since Zenoh does not say
how many it dropped). For many messages a tick that are only read at the next decision: an agent's
neighbours' intents, 50 a tick in dense traffic, where a callback for each (taking the GIL from a
receive thread every time) cost each of 52 agents 8.4-8.9 ms of CPU a tick on Zenoh's threads,
pulled 1.5-2.4 ms (``benchmarks/bench_distributed_traffic.py``, real time, 2 cores).

Shared memory is off (``transport/shared_memory``): Zenoh's default puts every payload above 3 kB
through it on one host, which with 52 agents exchanging 5 kB intents kept both cores busy on its
receive threads for the first 20-30 s of a run (most commands of that time missed in real time)
and about 1.5x the CPU a tick after it (1295-1381 against 860-903 ms, all processes).

Bounded memory. Each data subscription holds at most ``max_backlog`` samples (and
``MAX_BACKLOG_BYTES``) not yet handed to its callback; beyond that its *oldest* sample is dropped
and counted in ``dropped`` (per subscription key expression), with a rate-limited warning. So a
flood on one key (a peer publishing faster than we read, or garbage from anyone who reaches the
port without ``--secure``) costs a bounded amount of memory and drops only that key's oldest
samples; the other subscriptions and the order between the samples kept are untouched. A sample
larger than ``codec.MAX_PAYLOAD_BYTES`` is dropped on arrival (counted as ``oversized``): no
receiver would accept it. Liveliness events are never dropped (they are declarations, not data).

All publishers use the same priority, reliable delivery and ``CongestionControl.BLOCK``: Zenoh then
delivers the messages one session publishes to one subscriber in publication order, and never
drops one because a queue is full (the lock-step clock relies on both).

Configuration (``zenoh_config``): ``mode`` is ``"router"``, ``"peer"`` or ``"client"``;
``listen`` / ``connect`` are lists of endpoints such as ``"tcp/0.0.0.0:7447"`` and
``"tcp/10.0.0.1:7447"``. Multicast scouting (and gossip) are always off: a session only ever talks
to the endpoints it is given. The link lease is short (``DEFAULT_LEASE_MS``, 3 s), so a peer that
vanishes without closing its connection is declared dead, and its liveliness tokens dropped, within
a few seconds; a process that dies closes its TCP connection and is seen at once. A host so loaded that a process is not scheduled
for a lease (dozens of agent processes on two cores) needs a longer one (``--lease-ms``).
"""
from __future__ import annotations

import json
import logging
import re
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable

import zenoh

from .bus import Callback, validate_key_expr
from .codec import MAX_PAYLOAD_BYTES

__all__ = ["DEFAULT_PORT", "DEFAULT_LEASE_MS", "ZenohBus", "zenoh_config", "LivelinessCallback"]

DEFAULT_PORT = 7447
DEFAULT_LEASE_MS = 3000  # link lease (ours): a vanished peer is dropped within it; keep-alive every 1/4
# Samples waiting per data subscription before its oldest is dropped (ours): a lock-step agent
# needs one percept and one intent per neighbour per tick, so 1000 is minutes of backlog at 1 Hz.
MAX_BACKLOG = 1000
MAX_BACKLOG_BYTES = 16 * 1024 * 1024  # per subscription (ours): bounds memory whatever the sizes
DROP_LOG_FIRST_N, DROP_LOG_EVERY = 5, 1000  # rate limit of the drop warnings, per subscription
MODES = ("router", "peer", "client")
LivelinessCallback = Callable[[str, bool], None]  # (token key, alive)

_log = logging.getLogger(__name__)
_zenoh_log_initialised = False


def _merge(base: dict, extra: dict) -> dict:
    """``extra`` laid over ``base``, recursively for nested sections."""
    out = dict(base)
    for k, v in extra.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


# settings that are optional sections in Zenoh's schema (absent until set): written whole, since a
# leaf of an absent section cannot be set
_WHOLE = frozenset({"connect/retry"})


def _leaves(d: dict, prefix: str = ""):
    """(path, value) of every leaf of a nested dict, paths as Zenoh's ``a/b/c``; lists are leaves."""
    for k, v in d.items():
        path = f"{prefix}/{k}" if prefix else k
        if isinstance(v, dict) and v and path not in _WHOLE:
            yield from _leaves(v, path)
        else:
            yield path, v


RETRY_INIT_MS, RETRY_MAX_MS = 250, 2000  # reconnect backoff of a client, first and longest wait (ours)


def zenoh_config(mode: str = "client", listen: Iterable[str] = (), connect: Iterable[str] = (), *,
                 lease_ms: int = DEFAULT_LEASE_MS, connect_timeout_ms: int = 1000,
                 extra: dict | None = None, base_file: str | None = None) -> zenoh.Config:
    """A Zenoh configuration: ``mode``, endpoints, no scouting, no shared memory, a short lease; ``extra`` (for
    example ``bus_schemas.security.secure_config``) laid over it. With ``base_file`` (a user's own
    Zenoh JSON5 file) that file is the base and only the settings above are written over it, one
    leaf at a time: everything else in the file (TLS, ACL, buffers, ...) is kept."""
    if mode not in MODES:
        raise ValueError(f"zenoh mode must be one of {', '.join(MODES)}, got {mode!r}")
    listen, connect = list(listen), list(connect)
    for ep in listen + connect:
        if not isinstance(ep, str) or "/" not in ep:
            raise ValueError(f"invalid zenoh endpoint {ep!r}: expected e.g. tcp/HOST:PORT")
    cfg: dict = {
        "mode": mode,
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"tx": {"lease": int(lease_ms), "keep_alive": 4}},
                      # no shared memory (Zenoh's default: on for payloads above 3 kB, as every 5 kB
                      # intent; module docstring): measured, it cost far more than it saved here
                      "shared_memory": {"enabled": False}},
        # no admin space, no timestamping: nothing beyond what the nodes publish
    }
    if listen:
        cfg["listen"] = {"endpoints": listen}
    elif mode != "router":
        cfg["listen"] = {"endpoints": []}
    if connect:
        # after a lost link, try again at 0.25, 0.5, 1, 2, 2, ... s (bounded backoff): an agent
        # partitioned from its world rejoins soon after the link is back (ours)
        cfg["connect"] = {"endpoints": connect, "timeout_ms": int(connect_timeout_ms),
                          "retry": {"period_init_ms": RETRY_INIT_MS, "period_max_ms": RETRY_MAX_MS,
                                    "period_increase_factor": 2.0}}
    if extra:
        cfg = _merge(cfg, extra)
    if base_file is not None:
        try:
            out = zenoh.Config.from_file(str(base_file))
        except (zenoh.ZError, OSError, ValueError) as err:
            raise ValueError(f"--zenoh-config {base_file}: cannot read it as a Zenoh configuration: {err}") from None
        for path, value in _leaves(cfg):
            try:
                out.insert_json5(path, json.dumps(value))
            except (zenoh.ZError, ValueError) as err:
                raise ValueError(f"--zenoh-config {base_file}: cannot set {path}: {err}") from None
        return out
    try:
        return zenoh.Config.from_json5(json.dumps(cfg))
    except zenoh.ZError as err:
        raise ValueError(f"invalid zenoh configuration: {err}") from None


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


class _PullHandle(_Handle):
    """A subscription whose samples wait in Zenoh's ring until ``drain`` takes them."""

    def __init__(self, bus: ZenohBus, entity, what: str, key_expr: str, capacity: int):
        super().__init__(bus, entity, what)
        self.key_expr, self.capacity = key_expr, capacity

    def drain(self) -> list[tuple[str, bytes]]:
        """The samples waiting, oldest first, as (key, payload). Oversized samples are dropped here
        (counted as on a pushed subscription)."""
        out: list[tuple[str, bytes]] = []
        if not self.active:
            return out
        take, n = self._entity.try_recv, 0
        while True:
            try:
                sample = take()
            except Exception:  # undeclared, or the session closed meanwhile
                break
            if sample is None:
                break
            n += 1
            if len(sample.payload) > MAX_PAYLOAD_BYTES:
                self._bus._count_drop("oversized", self.key_expr)
                continue
            out.append((str(sample.key_expr), sample.payload.to_bytes()))
        if n >= self.capacity:  # the ring was full: Zenoh may have dropped its oldest (it does not say how many)
            self._bus._ring_full(self.key_expr, self.capacity)
        return out


class _Backlog:
    """One subscription's samples not yet dispatched: bounded by count and bytes, drop-oldest."""

    __slots__ = ("what", "limit", "limit_bytes", "items", "sizes", "bytes", "dropped")

    def __init__(self, what: str, limit: int | None, limit_bytes: int | None):
        self.what, self.limit, self.limit_bytes = what, limit, limit_bytes
        self.items: deque = deque()
        self.sizes: deque = deque()
        self.bytes = 0
        self.dropped = 0

    def add(self, item, size: int) -> int:
        """Append; return how many old items were dropped to make room."""
        self.items.append(item)
        self.sizes.append(size)
        self.bytes += size
        n = 0
        while self.limit is not None and len(self.items) > 1 and (
                len(self.items) > self.limit or self.bytes > self.limit_bytes):
            self.pop()
            n += 1
        self.dropped += n
        return n

    def pop(self):
        self.bytes -= self.sizes.popleft()
        return self.items.popleft()


class ZenohBus:
    """A ``Bus`` on a Zenoh session (owned by the bus unless ``session`` is given)."""

    def __init__(self, session: zenoh.Session | None = None, *, mode: str = "client",
                 listen: Iterable[str] = (), connect: Iterable[str] = (), lease_ms: int = DEFAULT_LEASE_MS,
                 open_timeout_s: float = 30.0, extra_config: dict | None = None, config_file: str | None = None,
                 max_backlog: int = MAX_BACKLOG):
        if not (isinstance(max_backlog, int) and max_backlog >= 1):
            raise ValueError(f"max_backlog must be an int >= 1, got {max_backlog!r}")
        _init_zenoh_log()
        self._owns = session is None
        self.session = session if session is not None else self._open(
            zenoh_config(mode, listen, connect, lease_ms=lease_ms, extra=extra_config, base_file=config_file),
            bool(list(connect)), open_timeout_s)
        self.mode = mode
        self._lock = threading.Lock()
        self._handles: list[_Handle] = []
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._closed = False
        self.callback_errors = 0
        self.published = 0
        self.max_backlog = max_backlog
        self.dropped: dict[str, int] = {}  # per subscription key expression (and "oversized")
        self._queues: dict[int, _Backlog] = {}  # per subscription: samples in arrival order
        self._seq = 0  # arrival order across all subscriptions
        self._pending = 0
        self._qcv = threading.Condition()
        self._dispatcher: threading.Thread | None = None

    @staticmethod
    def _open(cfg: zenoh.Config, connecting: bool, timeout_s: float) -> zenoh.Session:
        """Open a session; while the endpoints to connect to are not up yet, retry until timeout."""
        t_end = time.monotonic() + timeout_s
        while True:
            try:
                return zenoh.open(cfg)
            except zenoh.ZError as err:
                if not connecting or time.monotonic() >= t_end:
                    raise ConnectionError(f"cannot open zenoh session: {_without_source(err)}") from None
                _log.info("zenoh: not connected yet (%s); retrying", _without_source(err))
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

    def subscribe(self, key_expr: str, callback: Callback, *, inline: bool = False) -> _Handle:
        """``Bus.subscribe``. ``inline``: the callback runs on Zenoh's receive thread, not on the
        dispatcher (module docstring, *Inline subscriptions*)."""
        validate_key_expr(key_expr)
        if not callable(callback):
            raise TypeError("callback must be callable")

        box: list[_Handle] = []
        if inline:
            def run_inline(sample: zenoh.Sample) -> None:  # on Zenoh's network thread, at once
                if len(sample.payload) > MAX_PAYLOAD_BYTES:
                    self._count_drop("oversized", key_expr)
                    return
                if self._closed or (box and not box[0].active):
                    return
                try:
                    callback(str(sample.key_expr), sample.payload.to_bytes())
                except Exception:
                    self.callback_errors += 1
                    _log.exception("subscriber %r raised on %r; continuing", key_expr, str(sample.key_expr))

            return self._declare(lambda: self.session.declare_subscriber(key_expr, self._direct(run_inline)),
                                 f"Subscription {key_expr!r} (inline)", box)

        backlog = _Backlog(key_expr, self.max_backlog, MAX_BACKLOG_BYTES)

        def handler(sample: zenoh.Sample) -> None:  # on Zenoh's network thread: queue and return
            if len(sample.payload) > MAX_PAYLOAD_BYTES:
                self._count_drop("oversized", key_expr)
                return
            data = sample.payload.to_bytes()
            self._push(box, callback, (str(sample.key_expr), data), backlog, len(data))

        return self._declare(lambda: self.session.declare_subscriber(key_expr, self._direct(handler)),
                             f"Subscription {key_expr!r}", box)

    def subscribe_pull(self, key_expr: str, capacity: int = MAX_BACKLOG) -> _PullHandle:
        """A subscription whose samples Zenoh keeps, at most ``capacity`` (the oldest dropped
        first), until the caller ``drain``s them (module docstring, *Pulled subscriptions*)."""
        validate_key_expr(key_expr)
        if not (isinstance(capacity, int) and capacity > 0):
            raise ValueError(f"capacity must be a positive int, got {capacity!r}")
        return self._declare(lambda: self.session.declare_subscriber(key_expr, zenoh.handlers.RingChannel(capacity)),
                             f"Subscription {key_expr!r} (pulled)",
                             handle=lambda entity, what: _PullHandle(self, entity, what, key_expr, capacity))

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            handles, self._handles = self._handles, []
            pubs, self._publishers = list(self._publishers.values()), {}
        with self._qcv:
            self._queues.clear()
            self._pending = 0
            self._qcv.notify_all()
            dispatcher = self._dispatcher
        if dispatcher is not None and dispatcher is not threading.current_thread():
            dispatcher.join(timeout=5.0)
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

        box: list[_Handle] = []
        backlog = _Backlog(f"liveliness {key_expr}", None, None)  # never dropped

        def handler(sample: zenoh.Sample) -> None:
            self._push(box, callback, (str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT), backlog, 0)

        return self._declare(
            lambda: self.session.liveliness().declare_subscriber(key_expr, self._direct(handler),
                                                                 history=history),
            f"Liveliness {key_expr!r}", box)

    # -- dispatch --------------------------------------------------------------------------------
    @staticmethod
    def _direct(fn):
        return zenoh.handlers.Callback(fn, indirect=False)

    def _push(self, box: list, callback, args: tuple, backlog: _Backlog, size: int) -> None:
        with self._qcv:
            if self._closed:
                return
            self._queues.setdefault(id(backlog), backlog)
            dropped_now = backlog.add((self._seq, box, callback, args), size)
            self._pending += 1 - dropped_now
            self._seq += 1
            if self._dispatcher is None:
                self._dispatcher = threading.Thread(target=self._dispatch, name="zenoh-bus-dispatch",
                                                    daemon=True)
                self._dispatcher.start()
            self._qcv.notify()
        if dropped_now:
            self._count_drop(backlog.what, None, backlog.dropped)

    def _count_drop(self, what: str, key_expr: str | None, total: int | None = None) -> None:
        with self._qcv:
            n = self.dropped[what] = total if total is not None else self.dropped.get(what, 0) + 1
        if n <= DROP_LOG_FIRST_N or n % DROP_LOG_EVERY == 0:
            _log.warning("zenoh bus: %s: %d samples dropped%s", what, n,
                         f" (larger than {MAX_PAYLOAD_BYTES} bytes, on {key_expr})" if key_expr else
                         f" (oldest first: more than {self.max_backlog} waiting)")

    def _ring_full(self, key_expr: str, capacity: int) -> None:
        what = f"{key_expr} (pulled, ring full)"  # dropped[what]: drains that found it full
        with self._qcv:
            n = self.dropped[what] = self.dropped.get(what, 0) + 1
        if n <= DROP_LOG_FIRST_N or n % DROP_LOG_EVERY == 0:
            _log.warning("zenoh bus: %s: its ring of %d samples was full (%d times): its oldest were dropped",
                         key_expr, capacity, n)

    def _dispatch(self) -> None:
        while True:
            with self._qcv:
                while not self._pending and not self._closed:
                    self._qcv.wait()
                if self._closed:
                    return
                # the oldest sample of all subscriptions: arrival order across keys is kept
                backlog = min((b for b in self._queues.values() if b.items), key=lambda b: b.items[0][0])
                _, box, callback, args = backlog.pop()
                self._pending -= 1
            if box and not box[0].active:
                continue
            try:
                callback(*args)
            except Exception:
                self.callback_errors += 1
                _log.exception("subscriber %r raised on %r; continuing", box[0].what if box else "?", args[0])

    # -- internals -------------------------------------------------------------------------------
    def _declare(self, make, what: str, box: list | None = None, handle=None) -> _Handle:
        with self._lock:
            if self._closed:
                raise RuntimeError("bus is closed")
        h = _Handle(self, make(), what) if handle is None else handle(make(), what)
        if box is not None:
            box.append(h)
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


def _without_source(err: Exception) -> str:
    """Zenoh's message without the Rust source location it ends with (`` at /root/.cargo/...rs:388.``)."""
    return re.sub(r"\s+at\s+\S+\.rs:\d+\.?\s*$", "", str(err)).rstrip(". ") or str(err)
