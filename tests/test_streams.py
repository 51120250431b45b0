"""Per-run random streams, the world's turn-rate limit, and intent that carries the sensor error."""
from __future__ import annotations

import math

import numpy as np
import pytest

import agent.mpc_logic as mpc_logic
from daa.runner import run_inprocess
from daa.table import RunSpec, specs_for
from world.engine import MAX_TURN_RATE_RAD_S, World
from world.grid import paper_encounter, paper_grid
from world.streams import STREAM_SCHEME, encounter_key


def _delays(sc) -> dict[int, float]:
    return {i: a.delay_s for i, a in World(sc).ac.items()}


def _first_errors(sc) -> np.ndarray:
    w = World(sc)
    return np.concatenate([np.concatenate(w.noise.errors(1, 2)), np.concatenate(w.noise.errors(2, 1))])


def test_draws_differ_across_the_encounters_of_one_seed():
    row = paper_grid("all", delay="stoch", sensor_errors=True, seed=3)
    delays = [tuple(_delays(sc).values()) for sc in row]
    errors = [_first_errors(sc) for sc in row]
    assert len({d for d in delays}) == len(row)  # 8 encounters, 8 different delay pairs
    for i in range(len(row)):
        for j in range(i + 1, len(row)):
            assert not np.allclose(errors[i], errors[j])
    # and the aircraft of one encounter draw from streams of their own
    assert all(d[0] != d[1] for d in delays)


def test_draws_are_reproducible_and_recorded():
    a = paper_encounter(90, 120, "all", delay="stoch", sensor_errors=True, seed=5)
    b = paper_encounter(90, 120, "all", delay="stoch", sensor_errors=True, seed=5)
    c = paper_encounter(90, 120, "all", delay="stoch", sensor_errors=True, seed=6)
    assert _delays(a) == _delays(b) and np.array_equal(_first_errors(a), _first_errors(b))
    assert _delays(a) != _delays(c)
    w = World(a)
    assert w.streams["seed"] == 5 and w.streams["scheme"] == STREAM_SCHEME
    assert w.streams["encounter_key"] == encounter_key(a.name)


def test_stochastic_run_keys_carry_the_stream_scheme():
    specs = specs_for([("auto", False, "partial"), ("stoch", True, "partial")], ["mpc"], seeds_stochastic=2)
    det, sto = specs[0], specs[-1]
    assert "streams=" not in det.key  # deterministic runs draw nothing: their keys are unchanged
    assert f"|streams={STREAM_SCHEME}|" in sto.key
    assert f"|0|streams={STREAM_SCHEME}|code=" in RunSpec("acasxu", "auto", True, "all", 45, 120, 0).key


def test_world_clips_a_command_beyond_the_turn_limit_and_records_it():
    sc = paper_encounter(90, 120, "partial", logic="none", delay=0.0, duration=20, t_cpa=10)
    w = World(sc)
    for _ in range(5):
        w.step({1: math.radians(10.0), 2: 0.0})
    w.step({1: math.radians(-1.0), 2: 0.0})
    res = w.result()
    assert res.applied[1][:5] == pytest.approx([MAX_TURN_RATE_RAD_S] * 5)
    assert res.applied[1][5] == pytest.approx(math.radians(-1.0))
    assert res.states[1][5, 3] - res.states[1][0, 3] == pytest.approx(5 * math.radians(2.0))
    s = res.summary()
    assert s["commands_clipped"] == {"1": 5, "2": 0}
    assert s["status"] == "degraded" and "commands_clipped" in s["degraded"]
    clip_events = [e for e in s["events"] if e["kind"] == "command_clipped"]
    assert len(clip_events) == 1 and clip_events[0]["ac_id"] == 1 and "10.000 deg/s" in clip_events[0]["detail"]


def test_world_refuses_a_non_finite_command_and_says_so():
    sc = paper_encounter(90, 120, "partial", logic="none", delay=0.0, duration=5, t_cpa=3)
    w = World(sc)
    w.step({1: math.radians(1.0), 2: 0.0})
    w.step({1: float("nan"), 2: 0.0})
    res = w.result()
    assert res.applied[1][0] == pytest.approx(math.radians(1.0))
    assert res.applied[1][1] == 0.0  # replaced as a missing command: no plan, so wings level
    assert res.summary()["commands_refused"] == {"1": 1, "2": 0}
    assert [e["detail"] for e in res.events if e["kind"] == "command_refused"] == [
        "refused command nan; flying wings level (no plan left)"]
    assert res.summary()["status"] == "degraded"


def test_a_clean_run_is_ok():
    res = run_inprocess(paper_encounter(90, 120, "partial", duration=60, t_cpa=40))
    assert res.summary()["status"] == "ok" and res.degraded == []


def _plan_predictions(monkeypatch, sensor_errors: bool):
    """Run an all-equipped encounter; return each plan-based prediction made and the truth."""
    seen = []
    real = mpc_logic.predict_track

    def spy(track, t, umax, n, dt=1.0, use_plan=True):
        out = real(track, t, umax, n, dt, use_plan)
        if use_plan and track.plan is not None:
            seen.append((track.ac_id, t, out.copy()))
        return out

    monkeypatch.setattr(mpc_logic, "predict_track", spy)
    sc = paper_encounter(90, 120, "all", sensor_errors=sensor_errors, seed=2, duration=160, t_cpa=110)
    res = run_inprocess(sc)
    assert seen, "no plan-based prediction was made"
    return seen, res


@pytest.mark.parametrize("sensor_errors", [True, False])
def test_plan_based_prediction_carries_the_sensor_error(monkeypatch, sensor_errors):
    seen, res = _plan_predictions(monkeypatch, sensor_errors)
    off_now = []
    for ac, t, pred in seen:
        k = int(round(t))
        truth = res.states[ac][k, :2]
        off_now.append(float(np.hypot(*(pred[0] - truth))))
    off_now = np.array(off_now)
    if sensor_errors:
        # where the observer thinks the neighbour is now is never exactly where it is
        assert off_now.min() > 1e-3
        assert 5.0 < np.median(off_now) < 150.0  # of the order of the 37.8 m per-axis SD
    else:
        assert off_now.max() < 1e-6  # perfect surveillance: the plan holds to the metre


@pytest.mark.needs_acasxu
def test_cli_run_that_needed_clipping_exits_degraded(monkeypatch, tmp_path):
    """A logic that commands beyond the limit: the run finishes, its results say so, exit code 3."""
    from typer.testing import CliRunner

    from daa.cli import EXIT_DEGRADED, app

    real_step = World.step

    def step(self, commands, solve_times=None):
        if self.k == 5:
            commands = {**commands, 2: math.radians(10.0)}
        return real_step(self, commands, solve_times)

    monkeypatch.setattr(World, "step", step)
    out = tmp_path / "r.json"
    r = CliRunner().invoke(app, ["run", "--logic", "acasxu", "--track", "180", "--out", str(out)])
    assert r.exit_code == EXIT_DEGRADED, r.output
    assert "degraded run (commands_clipped)" in r.output
    s = __import__("json").loads(out.read_text())
    assert s["status"] == "degraded" and s["commands_clipped"]["2"] == 1


def _damaged_networks(tmp_path, monkeypatch):
    """A copy of the network folder with network 1_1 cut to half its size (and no checksums, so the
    parser, not the checksum, meets the damage). ``--acasxu-dir`` sets DAA_ACASXU_DIR for the
    process: monkeypatch puts the original back after the test."""
    import os
    import shutil

    src = os.environ.get("DAA_ACASXU_DIR") or str(__import__("pathlib").Path(__file__).resolve().parents[2]
                                                   / "shared" / "acasxu")
    monkeypatch.setenv("DAA_ACASXU_DIR", src)
    dst = tmp_path / "nets"
    shutil.copytree(src, dst)
    (dst / "SHA256SUMS").unlink()
    f = dst / "ACASXU_run2a_1_1_batch_2000.nnet"
    data = f.read_bytes()
    f.write_bytes(data[: len(data) // 2])
    return dst


@pytest.mark.needs_acasxu
def test_a_damaged_network_fails_the_run_loudly(tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from daa.cli import app

    nets = _damaged_networks(tmp_path, monkeypatch)
    out = tmp_path / "r.json"
    r = CliRunner().invoke(app, ["run", "--logic", "acasxu", "--acasxu-dir", str(nets), "--out", str(out)])
    assert r.exit_code == 1, r.output
    assert "the run failed, no result" in r.output and "ACASXU_run2a_1_1_batch_2000.nnet" in r.output
    assert not out.exists()  # nothing that looks like a result


@pytest.mark.needs_acasxu
def test_a_damaged_network_fails_the_sweep_and_records_no_run(tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from daa.cli import app

    nets = _damaged_networks(tmp_path, monkeypatch)
    out = tmp_path / "t"
    r = CliRunner().invoke(app, ["table", "--logic", "acasxu", "--rows", "auto-nosens-partial",
                                 "--encounters", "90/120", "--workers", "1", "--acasxu-dir", str(nets),
                                 "--out", str(out), "--t-cpa", "60", "--duration", "120"])
    assert r.exit_code == 1, r.output
    runs = out / "runs.jsonl"
    assert not runs.exists() or runs.read_text().strip() == ""


def test_a_published_plan_gives_the_intent_path_its_heading_not_the_noisy_velocity():
    """The intent path of a neighbour that publishes its plan starts at the observed position
    (the position error stays) with the plan's velocity (the velocity error does not bend it)."""
    from agent.prediction import predict_track
    from agent.types import Pose, Track, TrackPlan

    v = 61.7
    plan = TrackPlan(10.0, 1.0, np.array([[v * k, 0.0] for k in range(5)]))  # east at 61.7 m/s
    noisy = Track(2, 11.0, v + 30.0, 20.0, v, 4.0, Pose(1e5, 20.0, 0.0), plan)  # 30/20 m off, 3.7 deg off
    path = predict_track(noisy, 11.0, math.radians(2.0), 60, use_plan=False)
    np.testing.assert_allclose(path[0], [v + 30.0, 20.0])  # from the observed position
    np.testing.assert_allclose(np.diff(path[:3], axis=0), [[v, 0.0], [v, 0.0]], atol=1e-9)  # the plan's velocity
    bare = Track(2, 11.0, v + 30.0, 20.0, v, 4.0, Pose(1e5, 20.0, 0.0))  # no plan: the observed velocity
    assert predict_track(bare, 11.0, math.radians(2.0), 60, use_plan=False)[1, 1] > 22.0  # bent north
