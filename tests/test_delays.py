"""Response-delay model: the paper's stated probabilities come from the standard lognormal form."""
from __future__ import annotations

import math

import numpy as np
import pytest

from world.delays import (
    AUTO,
    DELAY_PRESETS,
    LOGNORMAL_MEAN,
    LOGNORMAL_SD,
    QUICK,
    SLOW,
    draw_delay,
    lognormal_cdf,
    lognormal_params,
    quantize_delay,
)


def _printed_formula_params(mu: float, sigma: float) -> tuple[float, float]:
    """The paper's printed (typo) parameterization, kept here only to show it fails."""
    return math.log(mu**2 / math.sqrt(mu**2 + 1)), math.sqrt(math.log(sigma**2 / math.sqrt(mu**2 + 1)))


def _cdf(x, mu_n, sigma_n):
    return 0.5 * (1 + math.erf((math.log(x) - mu_n) / (sigma_n * math.sqrt(2))))


def test_constants():
    assert (AUTO, QUICK, SLOW) == (1.0, 4.0, 12.0)
    assert (LOGNORMAL_MEAN, LOGNORMAL_SD) == (4.0, 2.5)
    assert DELAY_PRESETS == {"auto": 1.0, "quick": 4.0, "slow": 12.0, "stoch": "lognormal"}


def test_lognormal_params_standard_form():
    mu_n, sigma_n = lognormal_params(4.0, 2.5)
    # moments of the lognormal recover the requested mean and SD
    mean = math.exp(mu_n + sigma_n**2 / 2)
    var = (math.exp(sigma_n**2) - 1) * math.exp(2 * mu_n + sigma_n**2)
    assert mean == pytest.approx(4.0, rel=1e-12)
    assert math.sqrt(var) == pytest.approx(2.5, rel=1e-12)


def test_paper_stated_probabilities():
    assert round(lognormal_cdf(1.0), 4) == 0.0167
    assert round(1.0 - lognormal_cdf(12.0), 4) == 0.0139


def test_printed_formula_would_fail():
    mu_p, s_p = _printed_formula_params(4.0, 2.5)
    p_lt1, p_gt12 = _cdf(1.0, mu_p, s_p), 1 - _cdf(12.0, mu_p, s_p)
    assert round(p_lt1, 4) == 0.0178 and round(p_gt12, 4) == 0.0400
    assert round(p_lt1, 4) != 0.0167 and round(p_gt12, 4) != 0.0139


def test_lognormal_cdf_shapes_and_support():
    assert lognormal_cdf(0.0) == 0.0
    assert lognormal_cdf(-3.0) == 0.0
    xs = np.array([[0.0, 1.0], [12.0, 1e6]])
    out = lognormal_cdf(xs)
    assert out.shape == (2, 2)
    assert out[0, 0] == 0.0 and out[1, 1] == pytest.approx(1.0)
    assert out[0, 1] == pytest.approx(lognormal_cdf(1.0))
    assert np.all(np.diff(lognormal_cdf(np.linspace(0.1, 30, 50))) > 0)


def test_empirical_lognormal_draws():
    rng = np.random.default_rng(12345)
    d = np.array([draw_delay(rng, "lognormal") for _ in range(200_000)])
    assert np.all(d > 0)
    assert abs(d.mean() - 4.0) < 0.05
    assert abs(d.std(ddof=1) - 2.5) < 0.05
    assert np.mean(d < 1.0) == pytest.approx(0.0167, abs=0.002)
    assert np.mean(d > 12.0) == pytest.approx(0.0139, abs=0.002)


def test_draw_delay_matches_vector_draw_stream():
    # draw_delay consumes the generator exactly like Generator.lognormal, one value per call
    a = np.random.default_rng(7)
    b = np.random.default_rng(7)
    mu_n, sigma_n = lognormal_params(4.0, 2.5)
    seq = [draw_delay(a, "stoch") for _ in range(100)]
    np.testing.assert_allclose(seq, b.lognormal(mu_n, sigma_n, size=100), rtol=0, atol=0)


def test_draw_delay_deterministic_specs_consume_no_randomness():
    rng = np.random.default_rng(1)
    state = rng.bit_generator.state
    assert draw_delay(rng, 12.0) == 12.0
    assert draw_delay(rng, 4) == 4.0
    assert draw_delay(rng, "auto") == 1.0
    assert draw_delay(rng, "slow") == 12.0
    assert rng.bit_generator.state == state
    with pytest.raises(ValueError):
        draw_delay(rng, "gamma")
    with pytest.raises(ValueError):
        draw_delay(rng, -1.0)


@pytest.mark.parametrize(
    "delta,steps",
    [(0.0, 0), (0.49, 0), (0.5, 1), (1.0, 1), (3.6, 4), (4.4, 4), (12.0, 12), (-0.3, 0), (11.5, 12)],
)
def test_quantize_delay(delta, steps):
    assert quantize_delay(delta) == steps
    assert isinstance(quantize_delay(delta), int)


def test_quantize_delay_other_step():
    assert quantize_delay(0.3, dt=0.1) == 3
    assert quantize_delay(0.15, dt=0.1) == 2
    assert quantize_delay(5.0, dt=2.0) == 3  # 2.5 steps rounds up
    with pytest.raises(ValueError):
        quantize_delay(float("nan"))
