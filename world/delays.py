"""Response delays: the time between an advisory and the aircraft's response (paper Section II-B).

Deterministic delays (auto / quick / slow) are fixed per scenario; the stochastic delay is one
lognormal draw per aircraft per run (domain-notes "Paper parameters").

The paper's printed lognormal parameterization is a typo (it gives P(d < 1 s) = 0.0178 and
P(d > 12 s) = 0.0400, not the paper's stated 0.0167 and 0.0139). We use the standard one, which
reproduces the stated figures (domain-notes "Lognormal delay: the paper's formula is a typo").
"""
from __future__ import annotations

import math

import numpy as np

AUTO_DELAY_S = 1.0  # s; "automatic" response by the flight management system, paper §II-B
QUICK_DELAY_S = 4.0  # s; "quick" remote-pilot response, paper §II-B
SLOW_DELAY_S = 12.0  # s; "slow" remote-pilot response, paper §II-B
AUTO, QUICK, SLOW = AUTO_DELAY_S, QUICK_DELAY_S, SLOW_DELAY_S

LOGNORMAL_MEAN = 4.0  # s; mean of the stochastic delay, paper §II-B
LOGNORMAL_SD = 2.5  # s; standard deviation of the stochastic delay, paper §II-B

LOGNORMAL = "lognormal"  # the spec string for a stochastic draw

DELAY_PRESETS: dict[str, float | str] = {
    "auto": AUTO_DELAY_S,
    "quick": QUICK_DELAY_S,
    "slow": SLOW_DELAY_S,
    "stoch": LOGNORMAL,
}

SIM_STEP_S = 1.0  # s; the simulation step t_e of the paper's dynamics (domain-notes "Frames")


def lognormal_params(mean: float = LOGNORMAL_MEAN, sd: float = LOGNORMAL_SD) -> tuple[float, float]:
    """(mu_n, sigma_n) of ln(d) for a lognormal with the given mean and SD (standard form):
    ``mu_n = ln(mu^2 / sqrt(mu^2 + sigma^2))``, ``sigma_n = sqrt(ln(1 + sigma^2 / mu^2))``."""
    if mean <= 0 or sd <= 0:
        raise ValueError(f"mean and sd must be positive, got {mean}, {sd}")
    mu_n = math.log(mean * mean / math.sqrt(mean * mean + sd * sd))
    sigma_n = math.sqrt(math.log1p(sd * sd / (mean * mean)))
    return mu_n, sigma_n


def _lognormal_cdf_scalar(x: float, mu_n: float, sigma_n: float) -> float:
    if x <= 0.0:
        return 0.0
    return 0.5 * (1.0 + math.erf((math.log(x) - mu_n) / (sigma_n * math.sqrt(2.0))))


def lognormal_cdf(x, mean: float = LOGNORMAL_MEAN, sd: float = LOGNORMAL_SD):
    """P(d <= x) for the lognormal with the given mean and SD. Scalar in, float out; array in, array out."""
    mu_n, sigma_n = lognormal_params(mean, sd)
    if np.ndim(x) == 0:
        return _lognormal_cdf_scalar(float(x), mu_n, sigma_n)
    xs = np.asarray(x, dtype=float)
    return np.array([_lognormal_cdf_scalar(v, mu_n, sigma_n) for v in xs.ravel()]).reshape(xs.shape)


def draw_delay(rng: np.random.Generator, spec: float | str) -> float:
    """One response delay (s).

    ``spec``: a number (deterministic delay in seconds, returned as is; no random numbers are
    consumed), ``"lognormal"`` (one draw with mean ``LOGNORMAL_MEAN`` and SD ``LOGNORMAL_SD``), or a
    key of ``DELAY_PRESETS`` ("auto", "quick", "slow", "stoch").
    """
    if isinstance(spec, str):
        if spec in DELAY_PRESETS:
            spec = DELAY_PRESETS[spec]
        if spec == LOGNORMAL:
            mu_n, sigma_n = lognormal_params(LOGNORMAL_MEAN, LOGNORMAL_SD)
            return float(rng.lognormal(mu_n, sigma_n))
        if isinstance(spec, str):
            raise ValueError(f"unknown delay spec {spec!r}")
    d = float(spec)
    if not math.isfinite(d) or d < 0:
        raise ValueError(f"delay must be a finite number >= 0, got {spec!r}")
    return d


def quantize_delay(delta: float, dt: float = SIM_STEP_S) -> int:
    """Delay in whole simulation steps.

    The 1 s simulation can only apply a command a whole number of steps after it is issued, so a
    continuous delay (a lognormal draw) must be mapped to steps. Rounding to the nearest step (halves
    round up) is our choice, not the paper's; the result is at least 0.
    """
    if dt <= 0:
        raise ValueError(f"dt must be positive, got {dt}")
    d = float(delta)
    if not math.isfinite(d):
        raise ValueError(f"delay must be finite, got {delta!r}")
    # The small epsilon keeps exact halves rounding up despite float error
    # (0.15 / 0.1 = 1.4999999999999998 is meant as 1.5 steps -> 2).
    return max(0, int(math.floor(d / dt + 0.5 + 1e-9)))
