"""The metrics of a density experiment: pure functions of the true trajectories of a traffic run.

A *conflict* is a predicted loss of DAA well clear: straight-line extrapolation of both aircraft's
true states at a sample shows a loss (the DO-365 volume of ``bus_schemas.well_clear``) within the
look-ahead. It is counted once per pair and encounter: the samples a pair is in conflict form
intervals, and intervals closer than ``MERGE_GAP_S`` are one encounter (a resolution that ends and
is re-detected a few seconds later is the same encounter, as BlueSky counts a conflict pair once
while it lasts). Losses of well clear, of rho and NMACs are counted the same way, from truth.

The *domino effect* compares a logic's run with the same traffic flown with no logic (every
aircraft on its route): the domino effect parameter (Bilimoria et al., "Performance evaluation of
airborne separation assurance for free flight", 2000; the stability measure of BlueSky's density
experiments, Hoekstra & Ellerbroek) is ``(C_on - C_off) / C_off``, and the *domino conflicts* are
the pairs in conflict with the logic on that never were with it off.

SI units; relative quantities are own - intruder (``bus_schemas.well_clear``).
"""
from __future__ import annotations

from itertools import combinations
from typing import Mapping

import numpy as np

from bus_schemas.well_clear import DO365_EN_ROUTE, WellClearParams
from world.metrics import NMAC, NmacParams, nmac, well_clear_violation

# s: the look-ahead of a conflict: DAIDALUS's lookahead_time in Configurations/DO_365B_no_SUM.conf,
# which bounds every alert level (as the bands logic's settings, bus_schemas.logic_settings)
CONFLICT_LOOKAHEAD_S = 180.0
# s: intervals of one pair closer than this are one encounter (ours: longer than a turn's reversal,
# 2 deg/s x 15 s = 30 deg, shorter than two aircraft at 60 m/s take to close 5 km)
MERGE_GAP_S = 15.0
RHO_M = 1.8 * 1852.0  # m: the MPC's separation radius rho, 1.8 NM (paper §IV); a loss of rho is HMD < rho


def predicted_loss(s, v, dz, lookahead_s: float = CONFLICT_LOOKAHEAD_S,
                   params: WellClearParams = DO365_EN_ROUTE) -> np.ndarray:
    """Whether straight flight from relative state (``s``, ``v``: (..., 2), ``dz``: (...)) loses
    well clear within [0, lookahead_s] (bool (...)): vertically ``|dz| <= ZTHR`` (level flight,
    TCOA = 0), and horizontally at some tau in the window ``|s + v tau| <= DMOD``, or ``HMD <= HMD*``
    with the modified tau in [0, TAUMOD] (``horizontal_wcv``).

    Closed form: the range is smallest at the clipped time of closest approach; while closing
    with HMD <= DMOD the modified tau falls monotonically (d tau / d tau_cpa = 1 + (DMOD^2 -
    HMD^2) / (|v|^2 u^2) > 0, u the time to CPA), so its least value in the window is at the
    window's end. Needs HMD* <= DMOD (DO-365 Phase I: equal)."""
    if params.HMD_STAR > params.DMOD:
        raise ValueError("predicted_loss needs HMD* <= DMOD (DO-365 Phase I: HMD* = DMOD)")
    s, v = np.asarray(s, dtype=float), np.asarray(v, dtype=float)
    sv = np.sum(s * v, axis=-1)
    vv = np.sum(v * v, axis=-1)
    ss = np.sum(s * s, axis=-1)
    moving = vv > 0.0
    tcpa = np.where(moving, -sv / np.where(moving, vv, 1.0), 0.0)
    t_min = np.clip(tcpa, 0.0, lookahead_s)
    r_min2 = ss + 2.0 * sv * t_min + vv * t_min ** 2
    by_range = r_min2 <= params.DMOD ** 2
    # the tau clause, where the window ends before the CPA (otherwise the range clause decides)
    hmd2 = np.maximum(ss - np.where(moving, sv ** 2 / np.where(moving, vv, 1.0), 0.0), 0.0)
    u = tcpa - lookahead_s  # time from the window's end to the CPA
    ahead = moving & (u > 0.0) & (hmd2 <= params.HMD_STAR ** 2)
    safe_u = np.where(ahead, u, 1.0)
    tau_end = safe_u - (params.DMOD ** 2 - hmd2) / (np.where(moving, vv, 1.0) * safe_u)
    by_tau = ahead & (tau_end <= params.TAUMOD) & (ss > params.DMOD ** 2)
    return (by_range | by_tau) & (np.abs(np.asarray(dz, dtype=float)) <= params.ZTHR)


def intervals(mask, merge_gap: int = 0) -> list[tuple[int, int]]:
    """The runs of True in ``mask`` as (first, last) indices, inclusive; runs separated by at most
    ``merge_gap`` False samples are one."""
    idx = np.flatnonzero(np.asarray(mask, dtype=bool))
    if idx.size == 0:
        return []
    breaks = np.flatnonzero(np.diff(idx) > merge_gap + 1)
    starts = np.concatenate([[idx[0]], idx[breaks + 1]])
    ends = np.concatenate([idx[breaks], [idx[-1]]])
    return [(int(a), int(b)) for a, b in zip(starts, ends)]


def traffic_metrics(positions: Mapping[int, np.ndarray], velocities: Mapping[int, np.ndarray],
                    spans: Mapping[int, tuple[int, int]], dt: float = 1.0,
                    lookahead_s: float = CONFLICT_LOOKAHEAD_S, merge_gap_s: float = MERGE_GAP_S,
                    params: WellClearParams = DO365_EN_ROUTE, rho_m: float = RHO_M,
                    nm: NmacParams = NMAC) -> dict:
    """Conflicts, losses of well clear, losses of rho and NMACs of a traffic run, per pair and in
    all, counting each pair's encounters once (``MERGE_GAP_S``). ``positions`` / ``velocities``:
    (T, 3) true states on the run's samples; ``spans``: the samples each aircraft flew (first,
    last, inclusive); a pair is scored only while both fly. A loss of well clear is the world's
    scoring volume (``world.metrics.well_clear_violation``), an NMAC ``world.metrics.nmac``."""
    gap = int(round(merge_gap_s / dt))
    conflicts: dict[str, int] = {}
    losses: dict[str, int] = {}
    rho: dict[str, float] = {}
    nmacs: dict[str, int] = {}
    ids = sorted(i for i in spans if i in positions)
    for i, j in combinations(ids, 2):
        lo, hi = max(spans[i][0], spans[j][0]), min(spans[i][1], spans[j][1])
        if lo > hi:
            continue
        w = slice(lo, hi + 1)
        pi, pj = np.asarray(positions[i][w], dtype=float), np.asarray(positions[j][w], dtype=float)
        vi, vj = np.asarray(velocities[i][w], dtype=float), np.asarray(velocities[j][w], dtype=float)
        d, dv = pi - pj, vi - vj
        # a cheap bound first: a pair farther apart than it can close in the look-ahead plus
        # TAUMOD (the tau clause holds up to |v| TAUMOD beyond DMOD) is clear
        reach = np.hypot(dv[:, 0], dv[:, 1]) * (lookahead_s + params.TAUMOD) + params.DMOD
        rng = np.hypot(d[:, 0], d[:, 1])
        near = rng <= reach
        if not near.any():
            continue
        k = f"{i}-{j}"
        pred = np.zeros(rng.size, dtype=bool)
        pred[near] = predicted_loss(d[near, :2], dv[near, :2], d[near, 2], lookahead_s, params)
        if pred.any():
            conflicts[k] = len(intervals(pred, gap))
        lost = np.zeros(rng.size, dtype=bool)
        lost[near] = well_clear_violation(pi[near], vi[near], pj[near], vj[near], params)
        if lost.any():
            losses[k] = len(intervals(lost, gap))
        if rng.min() < rho_m:
            rho[k] = float(rng.min())
        hit = nmac(pi, pj, nm)
        if hit.any():
            nmacs[k] = len(intervals(hit, gap))
    return {"conflicts": int(sum(conflicts.values())), "conflict_pairs": conflicts,
            "ldwc": int(sum(losses.values())), "ldwc_pairs": losses,
            "rho_losses": len(rho), "rho_pairs": rho,
            "nmac": int(sum(nmacs.values())), "nmac_pairs": nmacs,
            "lookahead_s": float(lookahead_s), "merge_gap_s": float(merge_gap_s), "rho_m": float(rho_m)}


def domino(on: dict, off: dict) -> dict:
    """The domino effect of a logic (``traffic_metrics`` of its run, and of the same traffic with
    no logic): the domino effect parameter (C_on - C_off) / C_off (None if C_off = 0), and the
    pairs in conflict with the logic on that never were with it off."""
    c_on, c_off = on["conflicts"], off["conflicts"]
    new = sorted(set(on["conflict_pairs"]) - set(off["conflict_pairs"]))
    return {"dep": None if c_off == 0 else (c_on - c_off) / c_off,
            "domino_conflicts": len(new), "domino_pairs": new,
            # intrusion prevention rate: the share of the no-logic losses of well clear prevented
            "ipr": None if off["ldwc"] == 0 else 1.0 - on["ldwc"] / off["ldwc"]}
