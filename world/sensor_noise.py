"""Sensor errors on the estimated position and velocity of other aircraft (paper Section II-C).

First-order autoregressive (AR(1)) errors, per axis (domain-notes "Sensor errors", after
Stroeve et al. 2020 as cited in the paper §II-C):

    e_{k+1} = a e_k + sqrt(1 - a^2) sigma w_k,   w_k ~ N(0, 1),

with a = 0.997 per 1 s step, so that sigma is the stationary SD. Each process starts from its
stationary distribution, e_0 ~ N(0, sigma^2). The step length is not stated in the sources; 1 s is
the project's assumption (domain-notes).

Every (observer, target) pair has its own independent position process and velocity process, each
2-D (east, north). Their random streams are derived from the seed, the encounter and the pair alone
(``world.streams``), so a pair's errors do not depend on which other pairs exist or on the order in
which pairs are queried, and two encounters drawn with one seed have independent errors.
"""
from __future__ import annotations

import math
from typing import Iterable

import numpy as np

from world import streams

SENSOR_POS_SD_M = 37.8  # m; stationary SD of position error, each axis (paper §II-C, Stroeve 2020)
SENSOR_VEL_SD_MPS = 4.08  # m/s; stationary SD of velocity error, each axis (paper §II-C, Stroeve 2020)
SENSOR_AR1_COEF = 0.997  # autocorrelation factor per step (paper §II-C, Stroeve 2020)
SENSOR_STEP_S = 1.0  # s; step of the AR(1) processes: an assumption (domain-notes "Sensor errors")



class AR1Noise:
    """An n-dimensional AR(1) process with independent axes, started from its stationary law."""

    def __init__(self, rng: np.random.Generator, n_dims: int, sigma: float, a: float):
        if not 0.0 <= a < 1.0:
            raise ValueError(f"AR(1) coefficient must be in [0, 1), got {a}")
        if sigma < 0:
            raise ValueError(f"sigma must be >= 0, got {sigma}")
        self._rng = rng
        self.n_dims = int(n_dims)
        self.sigma = float(sigma)
        self.a = float(a)
        self._innov_sd = math.sqrt(1.0 - self.a * self.a) * self.sigma
        self._e = self.sigma * rng.standard_normal(self.n_dims)

    @property
    def current(self) -> np.ndarray:
        """The current error, without advancing."""
        return self._e.copy()

    def step(self) -> np.ndarray:
        """Return the current error e_k, then advance the process to e_{k+1}."""
        e = self._e
        # _e is rebound to a new array, so the returned one is never touched by the process again.
        self._e = self.a * e + self._innov_sd * self._rng.standard_normal(self.n_dims)
        return e


class SensorErrorModel:
    """AR(1) sensor errors of each observer's estimate of each target.

    ``encounter``: the encounter's stream key (``world.streams.encounter_key`` of its name).
    ``pairs``: the (observer, target) aircraft-id pairs (non-negative ints, observer != target).
    ``errors(observer, target)`` returns ``(dpos (2,), dvel (2,))`` (m, m/s, east/north) and advances
    that pair's processes one step: call it exactly once per pair per 1 s tick.
    """

    def __init__(
        self,
        seed: int,
        pairs: Iterable[tuple[int, int]],
        pos_sd: float = SENSOR_POS_SD_M,
        vel_sd: float = SENSOR_VEL_SD_MPS,
        a: float = SENSOR_AR1_COEF,
        encounter: int = 0,
    ):
        self.seed = int(seed)
        self.encounter = int(encounter)
        self._proc: dict[tuple[int, int], tuple[AR1Noise, AR1Noise]] = {}
        for obs, tgt in pairs:
            obs, tgt = int(obs), int(tgt)
            if obs == tgt:
                raise ValueError(f"observer and target must differ, got ({obs}, {tgt})")
            if obs < 0 or tgt < 0:
                raise ValueError(f"aircraft ids must be non-negative, got ({obs}, {tgt})")
            if (obs, tgt) in self._proc:
                continue
            self._proc[(obs, tgt)] = (
                AR1Noise(streams.stream(self.seed, self.encounter, streams.SENSOR_POS, obs, tgt), 2, pos_sd, a),
                AR1Noise(streams.stream(self.seed, self.encounter, streams.SENSOR_VEL, obs, tgt), 2, vel_sd, a),
            )

    @property
    def pairs(self) -> list[tuple[int, int]]:
        return list(self._proc)

    def errors(self, observer: int, target: int) -> tuple[np.ndarray, np.ndarray]:
        try:
            pos, vel = self._proc[(int(observer), int(target))]
        except KeyError:
            raise KeyError(f"no sensor-error process for pair ({observer}, {target})") from None
        return pos.step(), vel.step()


class NoSensorErrors:
    """Perfect surveillance, with the interface of ``SensorErrorModel``: all errors are zero."""

    def __init__(self, seed: int | None = None, pairs: Iterable[tuple[int, int]] = ()):
        self.seed = seed
        self._pairs = [(int(o), int(t)) for o, t in pairs]

    @property
    def pairs(self) -> list[tuple[int, int]]:
        return list(self._pairs)

    def errors(self, observer: int, target: int) -> tuple[np.ndarray, np.ndarray]:
        return np.zeros(2), np.zeros(2)
