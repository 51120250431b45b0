"""What an aircraft knows: its own state, its estimates of the others, and what it decides.

These are the agent's internal types (estimator output, controller output). They are not wire
formats: those live in ``bus_schemas`` and are converted to these at the agent's edge.
All quantities are SI, in the local ENU frame: x east, y north, sigma counter-clockwise from +x.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Pose:
    """A position and heading: a waypoint or a state (m, m, rad)."""

    x: float
    y: float
    sigma: float

    def as_array(self) -> np.ndarray:
        return np.array([self.x, self.y, self.sigma], dtype=float)


@dataclass(frozen=True)
class OwnState:
    """The aircraft's own state at time t (s), as its navigation system reports it."""

    t: float
    x: float
    y: float
    sigma: float
    speed: float  # m/s, constant in the paper's model

    @property
    def pose(self) -> Pose:
        return Pose(self.x, self.y, self.sigma)


@dataclass(frozen=True)
class TrackPlan:
    """A neighbour's published planned trajectory: positions at t0, t0+dt, ... (m)."""

    t0: float
    dt: float
    xy: np.ndarray  # shape (K, 2)
    # m/s, at least the fastest step of xy (agent.neighbours.plan_speed), when its maker knows one
    # without reading the points; None: computed from them
    speed_bound: float | None = None


class MeanPlan:
    """A TrackPlan whose points are the mean of a neighbour's newest plan and the one before it,
    computed when first read (``xy``): every neighbour observed gets one each tick, and a logic's
    neighbour filter (agent/neighbours.py) reads the points of only those it may predict; with 50
    aircraft an agent would otherwise average 49 plans of 301 points a tick. The same numbers as
    averaging at once (``mean``: the averaging, given the plans)."""

    __slots__ = ("t0", "dt", "_mean", "_xy", "speed_bound")

    def __init__(self, t0: float, dt: float, mean, speed_bound: float | None = None):
        self.t0, self.dt, self._mean, self._xy = t0, dt, mean, None
        self.speed_bound = speed_bound  # as TrackPlan's: the mean of two plans is no faster than their mean speed

    @property
    def xy(self) -> np.ndarray:
        if self._xy is None:
            self._xy, self._mean = self._mean(), None
        return self._xy


@dataclass(frozen=True)
class Track:
    """The own aircraft's estimate of one neighbour at time t.

    Position and velocity come from (possibly noisy) surveillance; heading and speed follow from
    the velocity. ``waypoint`` is the neighbour's published intent (its next waypoint), ``plan`` its
    published planned trajectory when its logic has one.
    """

    ac_id: int
    t: float
    x: float
    y: float
    vx: float
    vy: float
    waypoint: Pose | None = None
    plan: TrackPlan | MeanPlan | None = None
    queued_turn_rates: tuple[float, ...] = ()  # commands it announced as already on their way
    sense: int = 0  # the resolution sense it announced (+1 left, -1 right, 0 none; Intent.sense)
    sense_since: float = 0.0  # when it took that sense (s)
    # the passing side it announced it keeps against the own aircraft (Intent.sides): orientation,
    # relative track (unit, its position minus the own), when it chose it (s); None: none announced
    side: tuple[int, float, float, float] | None = None

    @property
    def speed(self) -> float:
        return float(np.hypot(self.vx, self.vy))

    @property
    def sigma(self) -> float:
        return float(np.arctan2(self.vy, self.vx))


@dataclass
class Decision:
    """What a logic decides at one step.

    ``turn_rate`` is the command issued now (rad/s, positive = left/counter-clockwise); the world
    applies it after the response delay. ``plan_u``/``plan_states`` are the full planned control
    and state sequences where the logic has them (MPC), starting at the decision time.
    """

    turn_rate: float
    plan_u: np.ndarray | None = None  # shape (N,)
    plan_states: np.ndarray | None = None  # shape (N+1, 3)
    info: dict = field(default_factory=dict)  # solve time, status, advisory name, ...
