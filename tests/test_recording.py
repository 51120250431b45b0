"""Rerun recordings of a run: what is recorded matches the run's own results, read back with Rerun's
own reader (``rerun.chunk.RrdReader``); per-process files merge into one recording; ``daa review``
without a screen explains itself with exit code 2."""
from __future__ import annotations

import json
import math
import re
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
from rerun.chunk import RrdReader
from typer.testing import CliRunner

from agent.recording import AgentRecorder
from bus_schemas import rerun_layout as L
from bus_schemas.vocabulary import SIDED_HORIZON
from daa.cli import app
from daa.recording import InProcessRecorder
from daa.runner import run_inprocess
from world import metrics
from world.grid import paper_encounter
from world.recording import WorldRecorder

SCEN = Path(__file__).resolve().parents[1] / "scenarios"
RUN_ID = "test-recording-90deg"


def load(path: Path):
    """(the recording's store entry, {entity path: [(sim_time s or None if static, {component: value})]})."""
    rd = RrdReader(path)
    [store] = rd.recordings()
    out = defaultdict(list)
    for ch in rd.stream():
        rb = ch.to_record_batch()
        comps = [c for c in rb.schema.names if ":" in c]
        if L.TIMELINE in rb.schema.names:
            ts = [v / 1e9 for v in rb.column(L.TIMELINE).cast(pa.int64()).to_pylist()]
        else:
            ts = [None] * rb.num_rows
        cols = {c: rb.column(c).to_pylist() for c in comps}
        for r in range(rb.num_rows):
            out[ch.entity_path].append((ts[r], {c: cols[c][r] for c in comps}))
    return store, out


def series(rec, entity: str) -> tuple[np.ndarray, np.ndarray]:
    """A Scalars time series (times s, values), sorted by time; one value per time."""
    rows = sorted((t, row["Scalars:scalars"][0]) for t, row in rec["/" + entity]
                  if t is not None and row.get("Scalars:scalars"))
    t = np.array([r[0] for r in rows])
    assert np.all(np.diff(t) > 0), f"{entity}: more than one value per time"
    return t, np.array([r[1] for r in rows])


def latest(rec, entity: str, component: str, t: float):
    """The component's value logged at time t."""
    vals = [row[component] for tt, row in rec["/" + entity] if tt == t and row.get(component) is not None]
    assert vals, f"{entity}:{component} has nothing at t={t}"
    return vals[-1]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """One short encounter recorded twice in one run: in-process into one file (as ``daa run
    --record``), and as a distributed run would, one file per process (world, each agent)."""
    d = tmp_path_factory.mktemp("recording")
    # The first 40 s of the 90 deg / 120 kt encounter with its CPA at 150 s: AC2's MPC plans and
    # manoeuvres from the start, and the minimum separation is the last sample (kept short: every
    # step is an IPOPT solve).
    sc = paper_encounter(90, 120, "partial", t_cpa=150.0, duration=40.0)
    combined = InProcessRecorder(d / "run.rrd", RUN_ID)
    world_rec = WorldRecorder(RUN_ID, path=d / "world.rrd")
    agent_recs: dict[int, AgentRecorder] = {}
    seen = []

    def on_step(world, decisions):
        combined.on_step(world, decisions)
        if not seen:
            world_rec.start(world)
            seen.append(world)
        else:
            world_rec.log_tick(world)
        for i, dec in decisions.items():
            if i not in agent_recs:
                agent_recs[i] = AgentRecorder(RUN_ID, i, path=d / f"ac{i}.rrd")
            agent_recs[i].log_decision(world.t, dec)

    try:
        res = run_inprocess(sc, RUN_ID, on_step=on_step)
    finally:
        combined.finish()
        world_rec.log_tick(seen[0])
        world_rec.close()
        for r in agent_recs.values():
            r.close()
    store, rec = load(d / "run.rrd")
    return sc, res, d, store, rec


def test_one_recording_with_the_run_id_and_a_blueprint(recorded):
    sc, res, d, store, rec = recorded
    assert (store.application_id, store.recording_id) == (L.APPLICATION_ID, RUN_ID)
    assert len(RrdReader(d / "run.rrd").blueprints()) == 1
    expected = [L.SETTINGS, L.separation("1-2"), L.loss_of_well_clear("1-2"), L.nmac("1-2"),
                L.plan(2), L.predictions(2)]
    for i in (1, 2):
        expected += [L.trail(i), L.position(i), L.planned_route(i), L.command_issued(i), L.command_in_effect(i),
                     L.command_sent(i)]
    missing = [e for e in expected if "/" + e not in rec]
    assert not missing
    assert all(t is None for t, _ in rec["/" + L.planned_route(1)])  # static


def test_separation_and_status_match_the_run(recorded):
    sc, res, d, store, rec = recorded
    t, sep = series(rec, L.separation("1-2"))
    np.testing.assert_array_equal(t, res.times)  # every sample 0..T, the last one included
    p1, p2 = res.states[1][:, :3], res.states[2][:, :3]
    np.testing.assert_allclose(sep, metrics.horizontal_separation(p1, p2), rtol=0, atol=1e-6)
    assert abs(sep.min() - res.metrics.hmd_m) <= 1e-6
    v = {i: np.stack([np.cos(res.states[i][:, 3]), np.sin(res.states[i][:, 3]), 0 * res.times], 1)
         * sc.aircraft[i - 1].speed for i in (1, 2)}
    _, lowc = series(rec, L.loss_of_well_clear("1-2"))
    np.testing.assert_array_equal(lowc.astype(bool), metrics.well_clear_violation(p1, v[1], p2, v[2]))
    assert bool(lowc.any()) == res.metrics.ldwc
    _, nm = series(rec, L.nmac("1-2"))
    assert bool(nm.any()) == res.metrics.nmac


def test_commands_issued_and_in_effect_show_the_delay(recorded):
    sc, res, d, store, rec = recorded
    T = len(res.times) - 1
    for i in (1, 2):
        t, eff = series(rec, L.command_in_effect(i))
        np.testing.assert_array_equal(t, res.times[:T])
        np.testing.assert_allclose(eff, np.degrees(res.applied[i]), rtol=0, atol=1e-12)
        _, iss = series(rec, L.command_issued(i))
        np.testing.assert_allclose(iss, np.degrees(res.issued[i]), rtol=0, atol=1e-12)
        _, sent = series(rec, L.command_sent(i))
        np.testing.assert_allclose(sent, iss, rtol=0, atol=1e-12)  # in-process nothing is lost
    assert res.delays_s[2] == 1.0 and np.abs(res.issued[2]).max() > 0  # AC2 manoeuvres, 1 s late
    _, iss = series(rec, L.command_issued(2))
    _, eff = series(rec, L.command_in_effect(2))
    np.testing.assert_array_equal(eff[1:], iss[:-1])
    assert eff[0] == 0.0


def test_plan_predictions_and_trail(recorded):
    sc, res, d, store, rec = recorded
    k = 20
    [strip] = latest(rec, L.plan(2), "LineStrips2D:strips", float(k))
    assert len(strip) == SIDED_HORIZON + 1  # N + 1 states
    np.testing.assert_allclose(strip[0], res.states[2][k, :2], atol=0.05)  # float32 on the map
    preds = latest(rec, L.predictions(2), "LineStrips2D:strips", float(k))
    labels = latest(rec, L.predictions(2), "LineStrips2D:labels", float(k))
    assert len(preds) == 1 and len(preds[0]) == SIDED_HORIZON + 1 and "AC1" in labels[0]
    T = len(res.times) - 1
    [trail] = latest(rec, L.trail(1), "LineStrips2D:strips", float(T))
    np.testing.assert_allclose(np.array(trail), res.states[1][:, :2], atol=0.05)


def test_settings_document(recorded):
    sc, res, d, store, rec = recorded
    [(t, row)] = rec["/" + L.SETTINGS]
    text = row["TextDocument:text"][0]
    assert t is None and row["TextDocument:media_type"] == ["text/markdown"]
    assert sc.name in text and f"| seed | {sc.seed} |" in text and RUN_ID in text
    settings = json.loads(re.search(r"```json\n(.*?)\n```", text, re.S).group(1))
    assert settings["scenario"] == res.scenario and settings["seed"] == res.seed
    assert settings["delays_s"] == {str(k): v for k, v in res.delays_s.items()}


def test_per_process_files_merge_into_the_same_recording(recorded, tmp_path):
    sc, res, d, store, rec = recorded
    parts = [d / "world.rrd", d / "ac1.rrd", d / "ac2.rrd"]
    for p in parts:
        assert load(p)[0].recording_id == RUN_ID
    out = tmp_path / "merged.rrd"
    r = CliRunner().invoke(app, ["merge-recordings", str(out), *map(str, parts)])
    assert r.exit_code == 0, r.output
    mstore, merged = load(out)
    assert (mstore.application_id, mstore.recording_id) == (L.APPLICATION_ID, RUN_ID)
    assert set(merged) == set(rec)
    for e in (L.separation("1-2"), L.command_in_effect(2), L.command_sent(2)):
        for a, b in zip(series(merged, e), series(rec, e)):
            np.testing.assert_array_equal(a, b)
    assert CliRunner().invoke(app, ["merge-recordings", str(out), str(tmp_path / "nope.rrd")]).exit_code == 2


def test_daa_run_record_writes_one_file(tmp_path):
    text = (SCEN / "paper_90deg_120kt_partial.toml").read_text()
    text = text.replace("duration_s = 600.0", "duration_s = 12.0").replace("seed = 0", "seed = 7")
    scen = tmp_path / "short.toml"
    scen.write_text(text)
    out = tmp_path / "out" / "short.rrd"
    r = CliRunner().invoke(app, ["run", "--scenario", str(scen), "--record", str(out)])
    assert r.exit_code == 0, r.output
    assert str(out) in r.output
    store, rec = load(out)
    assert store.recording_id.startswith("paper-90deg-120kt-partial-s7-")
    [(_, row)] = rec["/" + L.SETTINGS]
    assert "paper-90deg-120kt-partial" in row["TextDocument:text"][0] and "| seed | 7 |" in row["TextDocument:text"][0]
    t, _ = series(rec, L.separation("1-2"))
    np.testing.assert_array_equal(t, np.arange(13.0))


def test_review_headless_exits_2_with_a_hint(tmp_path, monkeypatch):
    f = tmp_path / "run.rrd"
    f.write_bytes(b"")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(sys, "platform", "linux")
    import daa.recording as recording

    monkeypatch.setattr(recording.subprocess, "call", lambda *a, **k: pytest.fail("must not start a viewer"))
    r = CliRunner().invoke(app, ["review", str(f)])
    assert r.exit_code == 2
    assert "screen" in r.output and "--web-viewer" in r.output and str(f) in r.output
    assert r.exception is None or isinstance(r.exception, SystemExit)


def test_review_with_a_screen_opens_the_viewer(tmp_path, monkeypatch):
    f = tmp_path / "run.rrd"
    f.write_bytes(b"")
    monkeypatch.setenv("DISPLAY", ":0")
    import daa.recording as recording

    calls = []
    monkeypatch.setattr(recording.subprocess, "call", lambda cmd, **k: calls.append(cmd) or 0)
    r = CliRunner().invoke(app, ["review", str(f)])
    assert r.exit_code == 0, r.output
    [cmd] = calls
    assert cmd[-1] == str(f) and "rerun_cli" in cmd
    assert CliRunner().invoke(app, ["review", str(tmp_path / "nope.rrd")]).exit_code == 2


def test_recorders_need_one_sink():
    with pytest.raises(ValueError):
        WorldRecorder("x")
    with pytest.raises(ValueError):
        AgentRecorder("x", 1)
    assert math.isfinite(L.colour(7)[0])


def test_traffic_aircraft_are_recorded_over_their_own_flights(tmp_path):
    # AC2 enters at t = 20 s; AC1 leaves the 5 km airspace at about t = 84 s (60 m/s east)
    from world.scenario import scenario_from_dict

    def ac(i, x, y, track, route, **kw):
        return {"id": i, "x_m": x, "y_m": y, "track_deg": track, "speed_kt": 116.6, "equipped": False,
                "route": [{"x_m": route[0], "y_m": route[1], "track_deg": track}], **kw}

    sc = scenario_from_dict({"name": "enter-leave", "duration_s": 120, "logic": "none",
                             "airspace": {"radius_m": 5_000.0},
                             "aircraft": [ac(1, 0.0, 0.0, 90, (5_000.0, 0.0)),
                                          ac(2, 0.0, 4_000.0, 180, (0.0, -5_000.0), enter_s=20.0)]})
    rec_ = InProcessRecorder(tmp_path / "t.rrd", "traffic-rec")
    try:
        res = run_inprocess(sc, "traffic-rec", on_step=rec_.on_step)
    finally:
        rec_.finish()
    _, rec = load(tmp_path / "t.rrd")
    (f1, l1), (f2, l2) = res.flights[1], res.flights[2]
    assert (f1, f2, l2) == (0, 20, 120) and 83 <= l1 <= 85

    def times(entity, component):
        return sorted(t for t, row in rec["/" + entity] if t is not None and row.get(component) is not None)

    pos2 = times(L.position(2), "Points2D:positions")
    assert pos2[0] == 20.0 and pos2 == [float(k) for k in range(20, 121)]  # nothing before it entered
    pos1 = times(L.position(1), "Points2D:positions")
    assert pos1 == [float(k) for k in range(0, l1 + 1)]  # its flight's samples, the last one included
    cleared = [t for t, row in rec["/" + L.position(1)] if t is not None and "Clear:is_recursive" in row]
    assert cleared == [float(l1 + 1)]  # off the map from the sample after its last
    np.testing.assert_allclose(latest(rec, L.position(1), "Points2D:positions", float(l1))[0], res.states[1][l1, :2])
    sep_t, sep = series(rec, L.separation("1-2"))
    np.testing.assert_array_equal(sep_t, np.arange(20.0, l1 + 1))  # the samples both fly
    np.testing.assert_allclose(sep, metrics.horizontal_separation(res.states[1][20:l1 + 1, :3],
                                                                  res.states[2][20:l1 + 1, :3]), atol=1e-6)
    issued1 = times(L.command_issued(1), "Scalars:scalars")
    assert issued1 == [float(k) for k in range(0, l1)]  # the steps it was flown
