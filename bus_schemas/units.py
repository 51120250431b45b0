"""SI conversion constants and heading helpers, for use at the edges only.

Everything on the bus and inside the agents and the world is SI (m, m/s, s, rad). Convert
aviation units (ft, kt, NM, degrees) exactly once, where data enters or leaves the system
(scenario files, ACAS Xu tables, plots), with these constants::

    altitude_m = 5000 * FT
    speed_mps = 250 * KT
    range_m = 5 * NM
    angle_rad = 30 * DEG
    speed_kt = speed_mps / KT

Frame conventions: local ENU, x east, y north (z up). ``sigma`` is the heading in radians
measured counter-clockwise from +x (east), the mathematical convention used by the models.
The aviation heading is in degrees measured clockwise from north. So east is sigma = 0 and
heading 090, north is sigma = pi/2 and heading 000.

The helpers accept a Python float (returning a float) or a numpy array (returning an array).
"""
from __future__ import annotations

import math

import numpy as np

FT: float = 0.3048  # m per foot (exact)
KT: float = 1852.0 / 3600.0  # m/s per knot (exact, ~0.514444)
NM: float = 1852.0  # m per nautical mile (exact)
DEG: float = math.pi / 180.0  # rad per degree
FPM: float = FT / 60.0  # m/s per foot per minute (vertical speed)

__all__ = [
    "FT",
    "KT",
    "NM",
    "DEG",
    "FPM",
    "aviation_heading_deg_to_sigma",
    "sigma_to_aviation_heading_deg",
]


def aviation_heading_deg_to_sigma(h):
    """Aviation heading (deg, clockwise from north) -> sigma (rad, CCW from east): radians(90 - h).

    Not wrapped: heading 0 gives pi/2, heading 270 gives -pi.
    """
    if np.ndim(h) == 0:
        return math.radians(90.0 - float(h))
    return np.radians(90.0 - np.asarray(h, dtype=float))


def sigma_to_aviation_heading_deg(s):
    """sigma (rad, CCW from east) -> aviation heading (deg, clockwise from north) in [0, 360)."""
    if np.ndim(s) == 0:
        h = (90.0 - math.degrees(float(s))) % 360.0
        return 0.0 if h >= 360.0 else h  # tiny negatives round up to 360.0 under %
    h = np.mod(90.0 - np.degrees(np.asarray(s, dtype=float)), 360.0)
    return np.where(h >= 360.0, 0.0, h)
