"""The DAA Well Clear volume of DO-365 (en-route, Phase I), horizontal: thresholds and tests.

One definition for both sides of the bus: the world scores loss of well clear with it
(``world.metrics``), and a logic that flies to the same volume (``agent.bands``, DAIDALUS-style)
predicts with it. Definitions follow ``/work/shared/docs/domain-notes.md`` ("DAA Well Clear"), which
takes them from NASA DAIDALUS (``WCV_TAUMOD.java``, ``Horizontal.java``).

Conventions: SI units (m, m/s, s); relative quantities are ``own - intruder``.
This module must not import from the ``agent`` or ``world`` packages.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bus_schemas.units import FT

# --- DAA Well Clear thresholds, DO-365 en-route Phase I (domain-notes "DAA Well Clear") ---------
DMOD_M = 4000.0 * FT  # 1219.2 m; DO-365 DMOD (DAIDALUS WCV_TAUMOD DTHR)
HMD_STAR_M = 4000.0 * FT  # 1219.2 m; DO-365 HMD* (= DMOD in DO-365 Phase I / DAIDALUS)
TAUMOD_S = 35.0  # s; DO-365 TAUMOD (DAIDALUS TTHR)
ZTHR_M = 450.0 * FT  # 137.16 m; DO-365 ZTHR, with TCOA = 0 (domain-notes)


@dataclass(frozen=True)
class WellClearParams:
    """DAA Well Clear thresholds (m, s). Defaults: DO-365 en-route Phase I."""

    DMOD: float = DMOD_M
    HMD_STAR: float = HMD_STAR_M
    TAUMOD: float = TAUMOD_S
    ZTHR: float = ZTHR_M


DO365_EN_ROUTE = WellClearParams()


# --- Well Clear ------------------------------------------------------------------------------------
def _as_xy(a) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    if a.shape[-1] != 2:
        raise ValueError(f"expected last axis of length 2, got shape {a.shape}")
    return a


def horizontal_tcpa(s, v) -> np.ndarray:
    """Horizontal time of closest approach ``-(s.v)/|v|^2`` (s), 0 where v = 0. Shape ``s.shape[:-1]``."""
    s, v = _as_xy(s), _as_xy(v)
    sv = np.sum(s * v, axis=-1)
    vv = np.sum(v * v, axis=-1)
    moving = vv > 0.0
    return np.where(moving, -sv / np.where(moving, vv, 1.0), 0.0)


def horizontal_miss_distance(s, v) -> np.ndarray:
    """Projected HMD ``|s + t_cpa v|`` (m), not clipped to any horizon (DAIDALUS ``Horizontal.dcpa``)."""
    s, v = _as_xy(s), _as_xy(v)
    t = horizontal_tcpa(s, v)
    return np.linalg.norm(s + t[..., None] * v, axis=-1)


def modified_tau(s, v, params: WellClearParams = DO365_EN_ROUTE) -> np.ndarray:
    """Modified tau ``(DMOD^2 - |s|^2)/(s.v)`` (s) where s.v < 0; NaN (no tau) where s.v >= 0."""
    s, v = _as_xy(s), _as_xy(v)
    sv = np.sum(s * v, axis=-1)
    ss = np.sum(s * s, axis=-1)
    closing = sv < 0.0
    return np.where(closing, (params.DMOD**2 - ss) / np.where(closing, sv, -1.0), np.nan)


def horizontal_wcv(s, v, params: WellClearParams = DO365_EN_ROUTE) -> np.ndarray:
    """Horizontal Well Clear violation (DAIDALUS ``WCV_TAUMOD.horizontal_WCV``).

    ``s``, ``v``: arrays (..., 2), relative horizontal position and velocity (own - intruder).
    Violation iff ``|s| <= DMOD`` or (``HMD <= HMD*`` and ``0 <= tau_mod <= TAUMOD``), where tau_mod
    exists only while closing (s.v < 0). Returns a bool array of shape ``s.shape[:-1]``.
    """
    s, v = _as_xy(s), _as_xy(v)
    s, v = np.broadcast_arrays(s, v)
    rng = np.linalg.norm(s, axis=-1)
    tau = modified_tau(s, v, params)
    with np.errstate(invalid="ignore"):  # NaN tau compares False: no tau, no tau condition
        tau_ok = (tau >= 0.0) & (tau <= params.TAUMOD)
    return (rng <= params.DMOD) | ((horizontal_miss_distance(s, v) <= params.HMD_STAR) & tau_ok)
