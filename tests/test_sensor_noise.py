"""AR(1) sensor errors: stationary SD, autocorrelation, stationary start, per-pair independence."""
from __future__ import annotations

import numpy as np
import pytest

from world.sensor_noise import (
    SENSOR_AR1_COEF,
    SENSOR_POS_SD_M,
    SENSOR_VEL_SD_MPS,
    AR1Noise,
    NoSensorErrors,
    SensorErrorModel,
)

N_STEPS = 200_000


def _run(proc: AR1Noise, n: int) -> np.ndarray:
    return np.array([proc.step() for _ in range(n)])


def _lag1(x: np.ndarray) -> float:
    """Lag-1 autocorrelation pooled over columns (known mean 0)."""
    return float(np.sum(x[1:] * x[:-1]) / np.sum(x[:-1] * x[:-1]))


def test_constants():
    assert SENSOR_POS_SD_M == 37.8
    assert SENSOR_VEL_SD_MPS == 4.08
    assert SENSOR_AR1_COEF == 0.997


def test_long_run_stationary_sd_and_autocorrelation():
    sigma = SENSOR_POS_SD_M  # the statistics scale with sigma; the model test covers the velocity SD
    # 8 independent axes x 200k steps. With a = 0.997 one axis alone gives an SD estimate with
    # ~3 % standard error; pooling 8 axes brings it to ~1 %, so the 3 % bound is a ~3-sigma test.
    proc = AR1Noise(np.random.default_rng(2024), n_dims=8, sigma=sigma, a=SENSOR_AR1_COEF)
    x = _run(proc, N_STEPS)
    assert x.shape == (N_STEPS, 8)
    sd = np.sqrt(np.mean(x**2))
    assert sd == pytest.approx(sigma, rel=0.03)
    assert _lag1(x) == pytest.approx(SENSOR_AR1_COEF, abs=0.001)


def test_model_processes_have_the_paper_sd_and_autocorrelation():
    model = SensorErrorModel(seed=99, pairs=[(1, 2), (2, 1)])
    pos, vel = [], []
    # 25k ticks x 4 axes per kind: SD standard error ~4 %, hence the looser 15 % bound here (it
    # catches a swapped or mis-scaled process; the tight SD check is the AR1Noise test above).
    # Lag-1 standard error ~2.5e-4.
    for _ in range(N_STEPS // 8):
        (p12, v12), (p21, v21) = model.errors(1, 2), model.errors(2, 1)
        pos.append(np.concatenate([p12, p21]))
        vel.append(np.concatenate([v12, v21]))
    pos, vel = np.array(pos), np.array(vel)
    assert np.sqrt(np.mean(pos**2)) == pytest.approx(SENSOR_POS_SD_M, rel=0.15)
    assert np.sqrt(np.mean(vel**2)) == pytest.approx(SENSOR_VEL_SD_MPS, rel=0.15)
    assert _lag1(pos) == pytest.approx(SENSOR_AR1_COEF, abs=0.001)
    assert _lag1(vel) == pytest.approx(SENSOR_AR1_COEF, abs=0.001)
    # The 8 axes (2 pairs x pos/vel x 2) are driven by mutually independent noise. The levels are
    # too persistent to correlate usefully, so correlate the innovations e_{k+1} - a e_k, which are
    # white: with 25k samples the standard error of a correlation is ~0.006.
    x = np.hstack([pos, vel])
    innov = x[1:] - SENSOR_AR1_COEF * x[:-1]
    c = np.corrcoef(innov.T)
    off = c[~np.eye(8, dtype=bool)]
    assert np.max(np.abs(off)) < 0.04


def test_first_sample_is_already_stationary_across_seeds():
    n_seeds = 4000
    first = [SensorErrorModel(seed, [(1, 2)]).errors(1, 2) for seed in range(n_seeds)]
    first_pos = np.array([p for p, _ in first])
    first_vel = np.array([v for _, v in first])
    # 8000 values each (2 axes x 4000 seeds): SD standard error ~0.8 %
    assert first_pos.std() == pytest.approx(SENSOR_POS_SD_M, rel=0.03)
    assert first_vel.std() == pytest.approx(SENSOR_VEL_SD_MPS, rel=0.03)
    assert abs(first_pos.mean()) < 4 * SENSOR_POS_SD_M / np.sqrt(2 * n_seeds)
    assert abs(first_vel.mean()) < 4 * SENSOR_VEL_SD_MPS / np.sqrt(2 * n_seeds)


def test_step_returns_current_then_advances():
    proc = AR1Noise(np.random.default_rng(0), 3, 5.0, 0.9)
    e0 = proc.current
    np.testing.assert_array_equal(proc.step(), e0)
    e1 = proc.current
    assert not np.array_equal(e0, e1)
    np.testing.assert_array_equal(proc.step(), e1)
    c = proc.current
    saved = c.copy()
    c += 1.0  # returned arrays are copies: mutating them leaves the process alone
    np.testing.assert_array_equal(proc.current, saved)
    out = proc.step()
    out += 1.0
    np.testing.assert_allclose(out - 1.0, saved, rtol=1e-12)


def test_pair_errors_independent_of_other_pairs_and_query_order():
    n = 50
    solo = SensorErrorModel(7, [(1, 2)])
    seq_solo = [solo.errors(1, 2) for _ in range(n)]

    crowd = SensorErrorModel(7, [(3, 1), (2, 1), (1, 3), (1, 2)])
    seq_crowd = []
    for k in range(n):
        order = [(2, 1), (1, 2), (3, 1), (1, 3)] if k % 2 else [(1, 3), (3, 1), (1, 2), (2, 1)]
        for pair in order:
            e = crowd.errors(*pair)
            if pair == (1, 2):
                seq_crowd.append(e)
    for (p_a, v_a), (p_b, v_b) in zip(seq_solo, seq_crowd):
        np.testing.assert_array_equal(p_a, p_b)
        np.testing.assert_array_equal(v_a, v_b)


def test_pairs_and_seeds_give_different_streams():
    a = SensorErrorModel(7, [(1, 2), (2, 1)])
    e12, e21 = a.errors(1, 2), a.errors(2, 1)
    assert not np.allclose(e12[0], e21[0])  # (1,2) and (2,1) are different pairs
    assert not np.allclose(e12[0], e12[1] * SENSOR_POS_SD_M / SENSOR_VEL_SD_MPS)  # pos vs vel streams
    b = SensorErrorModel(8, [(1, 2)])
    assert not np.allclose(e12[0], b.errors(1, 2)[0])
    c = SensorErrorModel(7, [(1, 2)])
    np.testing.assert_array_equal(c.errors(1, 2)[0], e12[0])  # reproducible


def test_unknown_and_invalid_pairs():
    model = SensorErrorModel(1, [(1, 2)])
    with pytest.raises(KeyError):
        model.errors(2, 1)
    with pytest.raises(ValueError):
        SensorErrorModel(1, [(1, 1)])


def test_no_sensor_errors_interface():
    model = NoSensorErrors(seed=3, pairs=[(1, 2)])
    dp, dv = model.errors(1, 2)
    np.testing.assert_array_equal(dp, np.zeros(2))
    np.testing.assert_array_equal(dv, np.zeros(2))
    assert model.pairs == [(1, 2)]


def test_an_aircraft_without_a_daa_logic_is_told_no_observations_and_changes_no_others_draws():
    """Percepts: an unequipped aircraft has no surveillance (no observations); an equipped one
    observes every other aircraft, with the same error draws whether or not the others observe."""
    from world.engine import World
    from world.grid import paper_encounter

    sc = paper_encounter(90.0, 120.0, "partial", delay="auto", sensor_errors=True, seed=4, logic="mpc")
    sc_all = sc.model_copy(update={"aircraft": [a.model_copy(update={"equipped": True}) for a in sc.aircraft]})
    blind = next(a.id for a in sc.aircraft if not a.equipped)
    seer = next(a.id for a in sc.aircraft if a.equipped)
    w, w_all = World(sc), World(sc_all)
    for _ in range(5):
        assert w.percept(blind).observations == []
        got, want = w.percept(seer).observations, w_all.percept(seer).observations
        assert [o.target for o in got] == [blind] and got == want  # the same noisy observation
        assert got[0].x != w.own_state(blind).x  # and it is noisy
        assert w_all.percept(blind).observations  # equipped, the same aircraft observes
        for world in (w, w_all):
            world.step({})
