"""Faults injected in user space on a bus's sending side, for tests (this kernel has no netem).

``FaultyBus(bus, FaultSpec.parse("drop=0.05,delay=0.2,dup=0.05,seed=1"))`` wraps any bus: each
message it publishes is lost with probability ``drop``; otherwise it is sent after a delay drawn
uniformly from [0, 2 x ``delay``] s (so messages also overtake each other: reordering), and sent a
second time, after another such delay, with probability ``dup``. Liveliness tokens and
subscriptions pass through untouched. Every draw comes from ``seed``; what was done is counted per
key kind (``counts``), so a test can compare what was lost with what the receiver noticed.
"""
from __future__ import annotations

import heapq
import itertools
import random
import threading
import time
from dataclasses import dataclass

__all__ = ["FaultSpec", "FaultyBus"]

MAX_DELAY_S = 10.0  # a larger mean delay is a typo, not a fault model (ours)


@dataclass(frozen=True)
class FaultSpec:
    drop: float = 0.0  # probability a message is lost
    delay_s: float = 0.0  # mean extra latency, s (uniform on [0, 2 x delay_s])
    duplicate: float = 0.0  # probability a sent message is sent twice
    seed: int = 0

    @classmethod
    def parse(cls, text: str) -> FaultSpec:
        """``drop=P,delay=S,dup=P,seed=N`` (any subset, any order); ValueError naming the part."""
        names = {"drop": "drop", "delay": "delay_s", "dup": "duplicate", "seed": "seed"}
        values: dict = {}
        for part in filter(None, (p.strip() for p in text.split(","))):
            name, sep, raw = part.partition("=")
            if not sep or name not in names:
                raise ValueError(f"--faults: {part!r} is not one of drop=P, delay=S, dup=P, seed=N")
            try:
                v = int(raw) if name == "seed" else float(raw)
            except ValueError:
                raise ValueError(f"--faults: {part!r}: not a number") from None
            values[names[name]] = v
        spec = cls(**values)
        for name in ("drop", "duplicate"):
            p = getattr(spec, name)
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"--faults: {name} must be a probability in [0, 1], got {p}")
        if not 0.0 <= spec.delay_s <= MAX_DELAY_S:
            raise ValueError(f"--faults: delay must be in [0, {MAX_DELAY_S:g}] s, got {spec.delay_s}")
        return spec


def _kind(key: str) -> str:
    """The last chunk of a key (``cmd``, ``intent``, ``percept``, ``tick``, ...): what counts are kept by."""
    return key.rsplit("/", 1)[-1]


class FaultyBus:
    """A bus whose ``publish`` loses, delays, reorders and duplicates messages (see module doc)."""

    def __init__(self, bus, spec: FaultSpec):
        self._bus, self.spec = bus, spec
        self._rng = random.Random(spec.seed)
        self._heap: list = []
        self._seq = itertools.count()
        self._cv = threading.Condition()
        self._closed = False
        self.counts: dict[str, dict[str, int]] = {}
        self._thread = threading.Thread(target=self._send_due, name="faults", daemon=True)
        self._thread.start()

    def __getattr__(self, name):  # subscribe, tokens, liveliness, stats: the wrapped bus's own
        return getattr(self._bus, name)

    def _count(self, key: str, what: str) -> None:
        c = self.counts.setdefault(_kind(key), {"sent": 0, "dropped": 0, "duplicated": 0})
        c[what] += 1

    def publish(self, key: str, payload: bytes) -> None:
        with self._cv:
            if self._rng.random() < self.spec.drop:
                self._count(key, "dropped")
                return
            self._count(key, "sent")
            copies = 2 if self._rng.random() < self.spec.duplicate else 1
            if copies == 2:
                self._count(key, "duplicated")
            now = time.monotonic()
            for _ in range(copies):
                due = now + self._rng.uniform(0.0, 2.0 * self.spec.delay_s)
                heapq.heappush(self._heap, (due, next(self._seq), key, payload))
            self._cv.notify()

    def _send_due(self) -> None:
        while True:
            with self._cv:
                while not self._closed and (not self._heap or self._heap[0][0] > time.monotonic()):
                    self._cv.wait(None if not self._heap else max(0.0, self._heap[0][0] - time.monotonic()))
                if self._closed:
                    return
                _, _, key, payload = heapq.heappop(self._heap)
            try:
                self._bus.publish(key, payload)
            except Exception:  # the bus closed under us: nothing more to send
                return

    def close(self) -> None:
        with self._cv:
            self._closed = True
            self._cv.notify_all()
        self._thread.join(timeout=5.0)
        self._bus.close()
