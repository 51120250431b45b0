"""How long the aircraft's own commands take to act, read off its own flight (an estimator).

The paper's agent assumes the mean of a lognormal delay (paper §III-B; domain-notes "Paper
parameters"); the draw is fixed for a run, so an aircraft drawn 24 s against the assumed 4 s plans
from a state 20 s stale for the whole run and weaves about its route (docs/mpc.md "The delay the
aircraft flies"). But the aircraft sees its own heading, and it knows every command it issued: a
delay of d steps means the turn rate flown over step k is the command issued at step k - d. Each
hypothesis d in 0..max_steps is kept while every observed step agrees with it; the estimate is the
hypothesis still standing that lies closest to the nominal delay (the larger of two as close: a
longer delay assumed is the safer error). While nothing has been commanded every hypothesis stands
and the estimate is the nominal one; a turn commanded and not yet seen rules out the delays shorter
than its age, so the estimate grows tick by tick until the response shows, and then it is exact.

A response that is not a dead time (an autopilot's lag, a missed command flown on the previous plan,
noise on the own heading) rules out every hypothesis: the estimate is then the nominal delay and
``consistent`` is False, so a run says that it flew on the assumption (``Decision.info``).

Pure: no clock, no I/O. The world's delay line starts wings level, so a command before the first
one issued is 0.
"""
from __future__ import annotations

import math

import numpy as np

# rad/s: a flown turn rate and a command this close are the same. The unicycle integrates the rate
# exactly (world.dynamics), so only float round-off separates them (~1e-15 rad/s); a turn-rate
# command's resolution on the wire is float64.
RATE_TOL_RAD_S = 1e-6
# steps: the longest delay considered. The lognormal's mean 4 s, SD 2.5 s (paper §II-B): 60 s is
# its 0.99999 quantile (P(d > 60 s) ~ 2e-6).
MAX_DELAY_STEPS = 60


class DeadTimeEstimator:
    """The delay, in whole steps of ``dt``, between a command issued and the turn it makes."""

    def __init__(self, nominal_steps: int, dt: float, max_steps: int = MAX_DELAY_STEPS,
                 tol: float = RATE_TOL_RAD_S):
        if not (isinstance(nominal_steps, int) and 0 <= nominal_steps):
            raise ValueError(f"nominal_steps must be a whole number >= 0, got {nominal_steps!r}")
        self.nominal = nominal_steps
        self.max_steps = max(int(max_steps), nominal_steps)
        self.dt = float(dt)
        self.tol = float(tol)
        self.standing = np.ones(self.max_steps + 1, dtype=bool)  # hypothesis d still agrees with every step
        # the commands issued at the last steps any hypothesis reaches back to, in a ring: the
        # command of step k at k % size, and which step each slot holds (-1: none)
        self._size = self.max_steps + 2
        self._u = np.zeros(self._size)
        self._k = np.full(self._size, -1, dtype=np.int64)
        self._first: int | None = None  # step of the first command issued
        self._heading: tuple[int, float] | None = None  # the last observed (step, unwrapped heading)

    @property
    def consistent(self) -> bool:
        """Some dead time explains every step observed so far."""
        return bool(self.standing.any())

    def estimate(self) -> int:
        """The standing hypothesis closest to the nominal delay (the larger on a tie); the nominal
        delay while none stands."""
        d = np.flatnonzero(self.standing)
        if not len(d):
            return self.nominal
        dist = np.abs(d - self.nominal)
        return int(d[dist == dist.min()].max())

    def observe(self, t: float, heading: float) -> None:
        """The own heading (rad, unwrapped: continuous across +-pi) at time t (s), before deciding."""
        k = int(round(t / self.dt))
        if self._heading is not None and k == self._heading[0] + 1 and self.standing.any():
            rate = (heading - self._heading[1]) / self.dt  # the turn rate flown over step k - 1
            d = np.flatnonzero(self.standing)
            j = k - 1 - d  # the step whose command each hypothesis says was flown
            if self._first is None:
                c, known = np.zeros(len(d)), np.ones(len(d), bool)  # nothing issued yet: the line held 0
            else:
                before = j < self._first  # the world's delay line held 0 then
                slot = j % self._size
                c = np.where(before, 0.0, self._u[slot])
                known = before | (self._k[slot] == j)  # no command issued at j: a tick missed
            self.standing[d[known & (np.abs(rate - c) > self.tol)]] = False
        self._heading = (k, float(heading))

    def issued(self, t: float, command: float) -> None:
        """The turn-rate command (rad/s) issued at time t (s)."""
        k = int(round(t / self.dt))
        if not math.isfinite(command):
            raise ValueError(f"command must be finite, got {command!r}")
        if self._first is None:
            self._first = k
        self._u[k % self._size] = float(command)
        self._k[k % self._size] = k
