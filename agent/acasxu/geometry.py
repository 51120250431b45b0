"""Turn a two-aircraft horizontal geometry into the ACAS Xu network inputs.

Project side: positions in metres in the local ENU frame (x east, y north), headings ``sigma``
counter-clockwise from +x (rad), speeds in m/s (see ``agent.types``).

Network side (README of the network folder, "Inputs"): rho (ft), theta (rad), psi (rad),
v_own (ft/s), v_int (ft/s). theta is the bearing of the intruder relative to ownship heading and
psi the intruder's heading relative to ownship heading, both counter-clockwise, so theta > 0 means
the intruder is on the LEFT (confirmed there by Reluplex property 5: theta in [0.2, 0.4] is
"approaching from the left" and expects strong right).
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["M_PER_FT", "FT_PER_M", "wrap_pi", "acas_inputs"]

M_PER_FT = 0.3048  # exact, international foot
FT_PER_M = 1.0 / M_PER_FT


def wrap_pi(angle: float) -> float:
    """Wrap an angle (rad) to [-pi, pi] (the result is in (-pi, pi])."""
    return math.atan2(math.sin(angle), math.cos(angle))


def _pair(v, what: str) -> tuple[float, float]:
    a = np.asarray(v, dtype=np.float64)
    if a.shape != (2,):
        raise ValueError(f"{what} must have shape (2,), got {a.shape}")
    x, y = float(a[0]), float(a[1])
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ValueError(f"{what} must be finite, got {v!r}")
    return x, y


def acas_inputs(own_xy, own_sigma: float, own_speed: float, int_xy, int_vxy) -> np.ndarray:
    """Network inputs ``[rho ft, theta rad, psi rad, v_own ft/s, v_int ft/s]`` as a (5,) array.

    own_xy, int_xy: positions (m, ENU). own_sigma: ownship heading (rad, CCW from +x / east).
    own_speed: ownship ground speed (m/s, >= 0). int_vxy: intruder velocity (m/s, ENU).
    Angles are wrapped to [-pi, pi]. Degenerate cases: at zero range theta is 0, and for a
    stationary intruder (zero velocity) psi is 0, since those bearings are undefined.
    Raw values are returned; the network clips them to its input box.
    """
    ox, oy = _pair(own_xy, "own_xy")
    ix, iy = _pair(int_xy, "int_xy")
    vx, vy = _pair(int_vxy, "int_vxy")
    sigma = float(own_sigma)
    v_own = float(own_speed)
    if not math.isfinite(sigma):
        raise ValueError(f"own_sigma must be finite, got {own_sigma!r}")
    if not (math.isfinite(v_own) and v_own >= 0.0):
        raise ValueError(f"own_speed must be finite and >= 0, got {own_speed!r}")

    dx, dy = ix - ox, iy - oy
    rho_m = math.hypot(dx, dy)
    theta = wrap_pi(math.atan2(dy, dx) - sigma) if rho_m > 0.0 else 0.0
    v_int = math.hypot(vx, vy)
    psi = wrap_pi(math.atan2(vy, vx) - sigma) if v_int > 0.0 else 0.0
    return np.array(
        [rho_m * FT_PER_M, theta, psi, v_own * FT_PER_M, v_int * FT_PER_M], dtype=np.float64
    )
