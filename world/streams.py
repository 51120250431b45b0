"""The random streams of a run: one per (seed, encounter, aircraft, purpose).

A stream is a PCG64 generator seeded by ``SeedSequence(entropy=seed, spawn_key=(purpose,
encounter, *ids))``. The encounter enters as a 32-bit key derived from the scenario name, so the
8 encounters of a Table 1 row drawn with seeds 0..9 are 80 independent runs, not 10 runs repeated
8 times; the same (seed, encounter) always gives the same draws, whatever logic flies it (common
random numbers across logics). Every stream's inputs are recorded with the run (``describe``).
"""
from __future__ import annotations

import hashlib

import numpy as np

STREAM_SCHEME = 2  # 1: draws from the seed alone (sessions 1-2); 2: (seed, encounter, aircraft, purpose)

# Purposes: the first word of every spawn key, so no two purposes can share a stream.
DELAY = 0xDE1  # one response-delay draw per aircraft (world/delays.py)
SENSOR_POS = 0x5E5  # AR(1) position error of one (observer, target) pair (world/sensor_noise.py)
SENSOR_VEL = 0x5E6  # AR(1) velocity error of one (observer, target) pair


def encounter_key(name: str) -> int:
    """A stable 32-bit key of an encounter's name (the first 4 bytes of its SHA-256)."""
    return int.from_bytes(hashlib.sha256(name.encode("utf-8")).digest()[:4], "big")


def stream(seed: int, encounter: int, purpose: int, *ids: int) -> np.random.Generator:
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    ss = np.random.SeedSequence(entropy=int(seed), spawn_key=(int(purpose), int(encounter), *map(int, ids)))
    return np.random.Generator(np.random.PCG64(ss))


def describe(seed: int, name: str) -> dict:
    """What a run records of its streams: enough to draw them again."""
    return {"scheme": STREAM_SCHEME, "seed": int(seed), "encounter": name, "encounter_key": encounter_key(name),
            "spawn_key": "(purpose, encounter_key, aircraft ids...)",
            "purposes": {"delay": DELAY, "sensor_pos": SENSOR_POS, "sensor_vel": SENSOR_VEL}}
