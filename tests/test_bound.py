"""The full-information bound: a hand-checkable case, a replay through the world, its errors."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

from bus_schemas.units import KT
from daa.bound import SEPARATION_M, BoundError, bound, ratio_tables, segment_min_distance
from daa.cli import app
from daa.runner import run_inprocess
from world.engine import MAX_TURN_RATE_RAD_S, World
from world.grid import paper_encounter
from world.scenario import scenario_from_dict

pytestmark = pytest.mark.slow  # the quick tier (-m "not slow") leaves these out: docs/contributing.md


def _stationary_intruder(D: float):
    """AC2 at 120 kt flies north through a (nearly) stationary AC1 at the origin, its route ending D
    beyond it; AC1 is unequipped."""
    return scenario_from_dict({"name": "stationary", "duration_s": 600, "seed": 0, "delay": 0.0, "aircraft": [
        {"id": 1, "x_m": 0.0, "y_m": 0.0, "track_deg": 180, "speed_kt": 1e-6, "equipped": False,
         "route": [{"x_m": 0.0, "y_m": -1e-3, "track_deg": 180}]},
        {"id": 2, "x_m": 0.0, "y_m": -D, "track_deg": 0, "speed_kt": 120, "equipped": True,
         "route": [{"x_m": 0.0, "y_m": D, "track_deg": 0}]}]})


def _analytic_afd(D: float, v: float, R: float) -> float:
    """Shortest path with turn radius r from (0, -D) heading north to the point (0, D), around the disk
    of radius R > r at the origin: a turn of radius r, the cross tangent to the disk, the disk's arc,
    the tangent to the end point. Flown at constant speed for 2D / v, the aircraft ends on the last
    straight, (length - 2D) short of the end point: that is the AFD."""
    r = v / MAX_TURN_RATE_RAD_S
    # heading psi of the first straight (clockwise from north): r cos psi + D sin psi = R + r
    psi = math.asin((R + r) / math.hypot(r, D)) - math.atan2(r, D)
    first_straight = D * math.cos(psi) - r * math.sin(psi)
    arc = R * (psi + math.pi / 2 - math.acos(R / D))
    length = r * psi + first_straight + arc + math.sqrt(D * D - R * R)
    return length - 2 * D


def test_bound_of_a_head_on_with_one_aircraft_manoeuvring_matches_the_geometry():
    v = 120 * KT
    D = v * 300.0
    b = bound(_stationary_intruder(D))
    expected = _analytic_afd(D, v, SEPARATION_M)
    assert 500.0 < expected < 700.0
    assert b.afd_m == pytest.approx(expected, rel=0.01)
    assert b.manoeuvring == [2]
    assert all(s.success for s in b.sides)  # both sides solved, and they mirror each other
    assert b.sides[0].afd_m == pytest.approx(b.sides[1].afd_m, rel=1e-4)


def test_bound_replayed_through_the_world_keeps_rho_and_gives_its_afd():
    sc = paper_encounter(90, 120, "all", delay=0.0, t_cpa=120, duration=260)  # World alone: no agents
    b = bound(sc)
    best = next(s for s in b.sides if s.side == b.side)
    assert sorted(b.manoeuvring) == [1, 2]
    for u in best.u.values():
        assert np.abs(u).max() <= MAX_TURN_RATE_RAD_S * (1 + 1e-6)
    w = World(sc)
    for k in range(sc.n_steps):
        w.step({i: float(np.clip(best.u[i][k], -MAX_TURN_RATE_RAD_S, MAX_TURN_RATE_RAD_S)) for i in best.u})
    res = w.result()
    for i in best.u:
        assert np.abs(res.states[i][:, :2] - best.xy[i]).max() < 0.05  # the NLP's dynamics are the world's
    assert res.metrics.afd_m == pytest.approx(b.afd_m, rel=1e-4, abs=0.5)
    rel = res.states[2][:, :2] - res.states[1][:, :2]
    assert segment_min_distance(rel) >= SEPARATION_M - 0.05
    assert res.metrics.ldwc is False and res.metrics.nmac is False


def test_no_logic_beats_the_bound():
    sc = paper_encounter(90, 120, "partial", t_cpa=120, duration=260)
    b = bound(sc)
    mpc = run_inprocess(sc).metrics
    assert mpc.hmd_m >= SEPARATION_M - 50.0  # the MPC kept (about) rho, so the bound's constraint applies to it
    assert b.afd_m > 0 and b.afd_m <= mpc.afd_m


def test_segment_min_distance_by_hand():
    # a segment passing 3 m from the origin, its ends 5 m away; and one whose nearest point is an end
    assert segment_min_distance(np.array([[-4.0, 3.0], [4.0, 3.0]])) == pytest.approx(3.0)
    assert segment_min_distance(np.array([[3.0, 4.0], [6.0, 8.0]])) == pytest.approx(5.0)


def test_bound_refuses_what_it_cannot_bound():
    three = scenario_from_dict({"name": "three", "duration_s": 10, "aircraft": [
        {"id": i, "x_m": 1000.0 * i, "y_m": 0.0, "track_deg": 0, "speed_kt": 120,
         "route": [{"x_m": 1000.0 * i, "y_m": 5000.0, "track_deg": 0}]} for i in (1, 2, 3)]})
    with pytest.raises(BoundError, match="two-aircraft"):
        bound(three)
    with pytest.raises(BoundError, match="no aircraft is equipped"):
        bound(paper_encounter(90, 120, "partial", logic="none", duration=20, t_cpa=10))


def test_ratio_tables_per_row_and_encounter():
    bounds = {"e1": {"scenario": "e1", "afd_bound_m": 100.0}, "e2": {"scenario": "e2", "afd_bound_m": 200.0}}
    spec = {"logic": "mpc", "delay": "auto", "sensor_errors": False, "equipage": "partial"}
    runs = [{"scenario": "e1", "afd_m": 150.0, "spec": spec}, {"scenario": "e2", "afd_m": 200.0, "spec": spec}]
    text = ratio_tables(runs, bounds)
    assert "| mpc | auto-nosens-partial | 2 | 1.25 | 1.50 |" in text
    assert "| mpc | auto-nosens-partial | e2 | 1 | 1.00 |" in text


def test_cli_bound_writes_and_reuses_its_results(tmp_path):
    runner = CliRunner()
    out = tmp_path / "b"
    r = runner.invoke(app, ["bound", "--encounters", "180/120", "--equipage", "partial", "--out", str(out)])
    assert r.exit_code == 0, r.output
    recs = [json.loads(x) for x in (out / "bounds.jsonl").read_text().splitlines()]
    assert [x["scenario"] for x in recs] == ["paper-180deg-120kt-partial"] and recs[0]["afd_bound_m"] > 0
    assert "paper-180deg-120kt-partial" in (out / "bounds.md").read_text()
    r = runner.invoke(app, ["bound", "--encounters", "180/120", "--equipage", "partial", "--out", str(out)])
    assert r.exit_code == 0 and len((out / "bounds.jsonl").read_text().splitlines()) == 1  # reused, not solved again
    r = runner.invoke(app, ["bound", "--equipage", "some", "--out", str(out)])
    assert r.exit_code == 2 and "--equipage" in r.output
    r = runner.invoke(app, ["table", "--encounters", "90/120", "--bound", str(out), "--out", str(tmp_path / "t")])
    assert r.exit_code == 2 and "has no bound for" in r.output and "paper-90deg-120kt-partial" in r.output


@pytest.mark.needs_acasxu
def test_table_only_done_aggregates_without_running_and_names_incomplete_rows(tmp_path):
    runner = CliRunner()
    out = tmp_path / "t"
    short = ["--logic", "acasxu", "--encounters", "90/120", "--t-cpa", "60", "--duration", "120", "--out", str(out)]
    r = runner.invoke(app, ["table", "--rows", "auto-nosens-partial", "--workers", "1", *short])
    assert r.exit_code == 0, r.output
    n_runs = len((out / "runs.jsonl").read_text().splitlines())
    r = runner.invoke(app, ["table", "--rows", "auto-nosens-partial,quick-nosens-partial", "--only-done", *short])
    assert r.exit_code == 0, r.output
    assert "Incomplete rows" in r.output and "quick-nosens-partial acasxu: 0 of 1 runs" in r.output
    tex = (out / "table.tex").read_text()  # the LaTeX table says so too
    assert "incomplete, aggregated over the runs finished: quick-nosens-partial acasxu: 0 of 1 runs" in tex
    assert len((out / "runs.jsonl").read_text().splitlines()) == n_runs  # nothing was run
    r = runner.invoke(app, ["table", "--rows", "quick-nosens-partial", "--only-done", *short])
    assert r.exit_code == 2 and "no finished run" in r.output
