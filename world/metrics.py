"""Safety and efficiency metrics of a simulated run: pure functions of trajectories.

Definitions follow ``/work/shared/docs/domain-notes.md`` (the project's authority), which takes the
DAA Well Clear definition from DO-365 / ED-275 (en-route, Phase I) as implemented by NASA DAIDALUS
(``WCV_tvar.java``, ``WCV_TAUMOD.java``, ``Horizontal.java``), and the run metrics (LDWC %, NMAC %,
HMD, AFD) from the paper, Section V-A ("Evaluation of the Performance").

Conventions: SI units (m, m/s, s); ENU frame, x east, y north, z up. Relative quantities are
``own - intruder``. Trajectories are sampled on a common time grid (1 s in this project); sample
indices are reported as the time of an event (``first_ldwc_t``), which equals seconds at dt = 1 s.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from itertools import combinations
from typing import Mapping

import numpy as np

from bus_schemas.vocabulary import MAX_TURN_RATE_RAD
from bus_schemas.well_clear import (  # noqa: F401  (the volume, re-exported: metrics are scored with it)
    DMOD_M, DO365_EN_ROUTE, FT, HMD_STAR_M, TAUMOD_S, ZTHR_M, WellClearParams, horizontal_miss_distance,
    horizontal_tcpa, horizontal_wcv, modified_tau)

# --- NMAC, paper Section V-A and domain-notes "DAA Well Clear" ---------------------------------
NMAC_HORIZONTAL_M = 500.0 * FT  # 152.4 m; NMAC horizontal, strict "<"
# 100 ft exactly is 30.48 m. Domain-notes and the paper print "30.5 m" (a rounding of 100 ft);
# we use the exact conversion. No simulated geometry in this project sits in the 2 cm between them.
NMAC_VERTICAL_M = 100.0 * FT  # 30.48 m; NMAC vertical, strict "<"


@dataclass(frozen=True)
class NmacParams:
    """NMAC thresholds (m). Both comparisons are strict ``<``."""

    horizontal: float = NMAC_HORIZONTAL_M
    vertical: float = NMAC_VERTICAL_M


NMAC = NmacParams()


# --- Well Clear (the horizontal volume is bus_schemas.well_clear) ----------------------------------
def vertical_wcv(sz, params: WellClearParams = DO365_EN_ROUTE) -> np.ndarray:
    """Vertical Well Clear violation with TCOA = 0: ``|s_z| <= ZTHR`` (bool array)."""
    return np.abs(np.asarray(sz, dtype=float)) <= params.ZTHR


def well_clear_violation(p_own, v_own, p_int, v_int, params: WellClearParams = DO365_EN_ROUTE) -> np.ndarray:
    """Loss of DAA Well Clear at each sample: horizontal AND vertical violation.

    Positions and velocities have shape (T, 3) (or any (..., 3)); returns bool (T,).
    """
    p_own, v_own, p_int, v_int = (np.asarray(a, dtype=float) for a in (p_own, v_own, p_int, v_int))
    s = p_own - p_int
    v = v_own - v_int
    return horizontal_wcv(s[..., :2], v[..., :2], params) & vertical_wcv(s[..., 2], params)


# --- NMAC and separation --------------------------------------------------------------------------
def horizontal_separation(p_a, p_b) -> np.ndarray:
    """Horizontal distance between two trajectories at each sample (m), shape (T,)."""
    d = np.asarray(p_a, dtype=float)[..., :2] - np.asarray(p_b, dtype=float)[..., :2]
    return np.linalg.norm(d, axis=-1)


def nmac(p_own, p_int, params: NmacParams = NMAC) -> np.ndarray:
    """NMAC at each sample: horizontal < 152.4 m and vertical < 30.48 m (both strict). Bool (T,)."""
    p_own, p_int = np.asarray(p_own, dtype=float), np.asarray(p_int, dtype=float)
    dz = np.abs(p_own[..., 2] - p_int[..., 2])
    return (horizontal_separation(p_own, p_int) < params.horizontal) & (dz < params.vertical)


def hmd(p_a, p_b) -> float:
    """HMD of a run (the metric): minimum horizontal distance between the pair over the run (m)."""
    return float(np.min(horizontal_separation(p_a, p_b)))


# --- Additional flight distance ---------------------------------------------------------------------
def path_length(p) -> float:
    """Horizontal length of the polyline through the samples of ``p`` (T, >=2) (m)."""
    xy = np.asarray(p, dtype=float)[:, :2]
    return float(np.sum(np.linalg.norm(np.diff(xy, axis=0), axis=-1)))


def additional_flight_distance(p_actual, p_planned) -> float:
    """AFD of one aircraft (m), paper Section V-A and domain-notes "Additional flight distance".

    (horizontal distance flown on the actual path - on the planned path, over the same time samples)
    + horizontal distance between the two end points. Both arrays must share the time grid.
    """
    a = np.asarray(p_actual, dtype=float)
    b = np.asarray(p_planned, dtype=float)
    if a.shape[0] != b.shape[0]:
        raise ValueError(f"actual and planned must have the same samples: {a.shape} vs {b.shape}")
    end_gap = float(np.linalg.norm(a[-1, :2] - b[-1, :2]))
    return (path_length(a) - path_length(b)) + end_gap


# --- Scoring a run ----------------------------------------------------------------------------------
# --- Chatter of the issued turn rate (ours; issue 12, benchmarks/reversals.py) ------------------
FULL_REVERSAL_SHARE = 1.9  # a sign change of u by at least 1.9 x the 2 deg/s limit (paper §IV) is full
WOBBLE_RAD_S = math.radians(0.5)  # a direction change: du reverses, both |du| >= this (3 deg bank at 120 kt)
SWING_RAD_S = math.radians(1.0)  # a swing's reversals: both changes >= 1 deg/s (issue 31, item 3)


def full_reversals(u, max_turn_rate: float = MAX_TURN_RATE_RAD) -> int:
    """Sign changes between consecutive commands of at least FULL_REVERSAL_SHARE x the limit."""
    u = np.asarray(u, dtype=float)
    return int(np.sum((u[:-1] * u[1:] < 0) & (np.abs(np.diff(u)) >= FULL_REVERSAL_SHARE * max_turn_rate)))


def direction_changes(u, tol: float = WOBBLE_RAD_S) -> int:
    """Steps where the change of u reverses sign, both changes at least ``tol``: the signature of a
    period-2 cycle of any amplitude, which a limit on the change alone hides from full_reversals."""
    du = np.diff(np.asarray(u, dtype=float))
    return int(np.sum((du[:-1] * du[1:] < 0) & (np.abs(du[:-1]) >= tol) & (np.abs(du[1:]) >= tol)))


def longest_swing(u, tol: float = SWING_RAD_S) -> int:
    """The longest run of consecutive reversals of the change of u, both changes of each at least
    ``tol``: 3 or more is the period-2 swing no pilot or autopilot would fly (issue 31, item 3)."""
    du = np.diff(np.asarray(u, dtype=float))
    rev = (du[:-1] * du[1:] < 0) & (np.abs(du[:-1]) >= tol) & (np.abs(du[1:]) >= tol)
    best = run = 0
    for r in rev:
        run = run + 1 if r else 0
        best = max(best, run)
    return int(best)


def pair_key(i: int, j: int) -> str:
    """Key of an unordered aircraft pair, lower id first: ``"1-2"``."""
    a, b = sorted((i, j))
    return f"{a}-{b}"


def _first_true(mask: np.ndarray) -> int | None:
    idx = np.flatnonzero(mask)
    return int(idx[0]) if idx.size else None


@dataclass
class PairMetrics:
    """Metrics of one aircraft pair in one run. Times are sample indices (s at dt = 1 s)."""

    i: int
    j: int
    hmd_m: float  # minimum horizontal distance over the run
    t_hmd: int  # sample index of that minimum (first one if tied)
    ldwc: bool  # loss of DAA Well Clear at any sample
    first_ldwc_t: int | None
    nmac: bool  # NMAC at any sample
    first_nmac_t: int | None
    ldwc_steps: int  # number of samples in LDWC

    @property
    def key(self) -> str:
        return pair_key(self.i, self.j)

    def to_dict(self) -> dict:
        return {
            "i": int(self.i),
            "j": int(self.j),
            "hmd_m": float(self.hmd_m),
            "t_hmd": int(self.t_hmd),
            "ldwc": bool(self.ldwc),
            "first_ldwc_t": self.first_ldwc_t,
            "nmac": bool(self.nmac),
            "first_nmac_t": self.first_nmac_t,
            "ldwc_steps": int(self.ldwc_steps),
        }


@dataclass
class RunMetrics:
    """Metrics of one run (paper Section V-A).

    ``ldwc``/``nmac``: occurred for any pair at any sample. ``hmd_m``: minimum over pairs of the
    pair HMD (``inf`` if the run has fewer than two aircraft). ``afd_m``: sum over aircraft.
    ``first_ldwc_t``: earliest sample index of an LDWC over all pairs, or None.
    """

    ldwc: bool
    nmac: bool
    hmd_m: float
    afd_m: float
    first_ldwc_t: int | None
    hmd_by_pair: dict[str, float] = field(default_factory=dict)  # keyed "i-j", i < j
    afd_by_aircraft: dict[int, float] = field(default_factory=dict)  # keyed by aircraft id
    pairs: dict[str, PairMetrics] = field(default_factory=dict)

    def to_dict(self) -> dict:
        """Plain-Python (JSON-ready) form. Aircraft ids become string keys, as JSON would make them."""
        return {
            "ldwc": bool(self.ldwc),
            "nmac": bool(self.nmac),
            "hmd_m": float(self.hmd_m),
            "afd_m": float(self.afd_m),
            "first_ldwc_t": self.first_ldwc_t,
            "hmd_by_pair": {k: float(v) for k, v in self.hmd_by_pair.items()},
            "afd_by_aircraft": {str(k): float(v) for k, v in self.afd_by_aircraft.items()},
            "pairs": {k: p.to_dict() for k, p in self.pairs.items()},
        }


def _check_traj(name: str, ac: int, a) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    if a.ndim != 2 or a.shape[1] != 3 or a.shape[0] < 1:
        raise ValueError(f"{name}[{ac}] must have shape (T, 3), got {a.shape}")
    return a


def score_run(
    positions: Mapping[int, np.ndarray],
    velocities: Mapping[int, np.ndarray],
    planned: Mapping[int, np.ndarray],
    wc: WellClearParams = DO365_EN_ROUTE,
    nm: NmacParams = NMAC,
    spans: Mapping[int, tuple[int, int]] | None = None,
) -> RunMetrics:
    """Score one run.

    ``positions[id]``: true positions (T, 3) at each sample; ``velocities[id]``: true velocities (T, 3)
    at the same samples; ``planned[id]``: the planned (unmodified) trajectory (T, 3) on the same samples.
    All aircraft share the time grid. Every unordered pair is scored.

    ``spans`` (traffic): per aircraft the samples it flew, first and last inclusive; None: all of
    them. An aircraft is scored only over its span: a pair only while both fly (a pair that never
    flies together is not scored at all), its AFD over its own flight, against the planned
    trajectory over the same samples. An aircraft absent from ``spans`` is not scored. Sample
    indices reported (``t_hmd``, ``first_ldwc_t``) stay those of the run.
    """
    ids = sorted(positions)
    if set(velocities) != set(ids) or set(planned) != set(ids):
        raise ValueError("positions, velocities and planned must have the same aircraft ids")
    pos = {k: _check_traj("positions", k, positions[k]) for k in ids}
    vel = {k: _check_traj("velocities", k, velocities[k]) for k in ids}
    plan = {k: _check_traj("planned", k, planned[k]) for k in ids}
    shapes = {a.shape for d in (pos, vel, plan) for a in d.values()}
    if len(shapes) != 1:
        raise ValueError(f"all trajectories must share the time grid, got shapes {sorted(shapes)}")

    n = next(iter(shapes))[0]
    span = {k: (0, n - 1) for k in ids} if spans is None else {k: tuple(spans[k]) for k in ids if k in spans}
    pairs: dict[str, PairMetrics] = {}
    for i, j in combinations(ids, 2):
        if i not in span or j not in span:
            continue
        lo, hi = max(span[i][0], span[j][0]), min(span[i][1], span[j][1])
        if lo > hi:
            continue  # never in the run together
        w = slice(lo, hi + 1)
        sep = horizontal_separation(pos[i][w], pos[j][w])
        wcv = well_clear_violation(pos[i][w], vel[i][w], pos[j][w], vel[j][w], wc)
        nmc = nmac(pos[i][w], pos[j][w], nm)
        t_min = int(np.argmin(sep))
        f_ldwc, f_nmac = _first_true(wcv), _first_true(nmc)
        pairs[pair_key(i, j)] = PairMetrics(
            i=i,
            j=j,
            hmd_m=float(sep[t_min]),
            t_hmd=lo + t_min,
            ldwc=bool(wcv.any()),
            first_ldwc_t=None if f_ldwc is None else lo + f_ldwc,
            nmac=bool(nmc.any()),
            first_nmac_t=None if f_nmac is None else lo + f_nmac,
            ldwc_steps=int(wcv.sum()),
        )

    afd = {k: additional_flight_distance(pos[k][s[0]:s[1] + 1], plan[k][s[0]:s[1] + 1]) for k, s in span.items()}
    first = [p.first_ldwc_t for p in pairs.values() if p.first_ldwc_t is not None]
    return RunMetrics(
        ldwc=any(p.ldwc for p in pairs.values()),
        nmac=any(p.nmac for p in pairs.values()),
        hmd_m=min((p.hmd_m for p in pairs.values()), default=math.inf),
        afd_m=float(sum(afd.values())),
        first_ldwc_t=min(first) if first else None,
        hmd_by_pair={k: p.hmd_m for k, p in pairs.items()},
        afd_by_aircraft=afd,
        pairs=pairs,
    )


# --- Aggregating a table row ----------------------------------------------------------------------
@dataclass
class RowStats:
    """Statistics of a table row (paper Table I): percentages of runs, and mean/SD over runs."""

    ldwc_pct: float
    nmac_pct: float
    hmd_mean: float
    hmd_sd: float
    afd_mean: float
    afd_sd: float
    n_runs: int

    def to_dict(self) -> dict:
        return {
            "ldwc_pct": float(self.ldwc_pct),
            "nmac_pct": float(self.nmac_pct),
            "hmd_mean": float(self.hmd_mean),
            "hmd_sd": float(self.hmd_sd),
            "afd_mean": float(self.afd_mean),
            "afd_sd": float(self.afd_sd),
            "n_runs": int(self.n_runs),
        }


def _sd(x: np.ndarray) -> float:
    # The paper does not say which SD it reports. We use the sample SD (ddof = 1, the unbiased-
    # variance estimator over the runs of a row) when n > 1, and 0 for a single run.
    return float(np.std(x, ddof=1)) if x.size > 1 else 0.0


def aggregate_row(runs: list[RunMetrics]) -> RowStats:
    """LDWC % and NMAC % = share of runs where it occurred at least once (x 100); HMD and AFD mean
    and sample SD (ddof = 1; 0 for one run) over the runs' ``hmd_m`` and ``afd_m``."""
    if not runs:
        raise ValueError("aggregate_row needs at least one run")
    h = np.array([r.hmd_m for r in runs], dtype=float)
    a = np.array([r.afd_m for r in runs], dtype=float)
    n = len(runs)
    return RowStats(
        ldwc_pct=100.0 * sum(bool(r.ldwc) for r in runs) / n,
        nmac_pct=100.0 * sum(bool(r.nmac) for r in runs) / n,
        hmd_mean=float(h.mean()),
        hmd_sd=_sd(h),
        afd_mean=float(a.mean()),
        afd_sd=_sd(a),
        n_runs=n,
    )
