"""Traffic (issue 32): aircraft that enter mid-run and leave the airspace, the density metrics
(world.conflicts) against hand-worked geometry, and random traffic reproducible from its seed."""
from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bus_schemas.well_clear import horizontal_wcv
from daa.runner import run_inprocess
from world import conflicts
from world.engine import World
from world.metrics import score_run
from world.scenario import ScenarioError, dump_toml, load_scenario, scenario_from_dict, to_toml_dict
from world.traffic import SPAWN_CLEAR_S, SPAWN_SEPARATION_M, TrafficSpec, draw_flights, traffic_scenario

BIN = Path(sys.executable).parent


def _ac(i, x, y, track, route, **kw):
    return {"id": i, "x_m": x, "y_m": y, "track_deg": track, "speed_kt": 116.6, "equipped": False,
            "route": [{"x_m": route[0], "y_m": route[1], "track_deg": track}], **kw}


# -- the world: entering and leaving ----------------------------------------------------------------
def _crossing(airspace: bool):
    """AC1 flies east from the origin (60 m/s); AC2 flies north from 18 km south of (18 km, 0) and
    passes the point AC1 reaches at t = 300 s at that time: a collision, unless AC1 has left a
    10 km airspace at t = 167 s."""
    return scenario_from_dict({"name": "leave", "duration_s": 400, "logic": "none",
                               **({"airspace": {"radius_m": 10_000.0}} if airspace else {}),
                               "aircraft": [_ac(1, 0.0, 0.0, 90, (10_000.0, 0.0)),
                                            _ac(2, 18_000.0, -18_000.0, 0, (18_000.0, 30_000.0))]})


def test_an_aircraft_that_leaves_the_airspace_stops_being_scored():
    without = run_inprocess(_crossing(False))
    assert without.metrics.nmac and without.metrics.hmd_m < 100.0  # the collision, had AC1 flown on
    res = run_inprocess(_crossing(True))
    first, last = res.flights[1]
    assert first == 0 and 166 <= last <= 168  # it left at 10 km / 60 m/s
    assert res.flights[2] == (0, 400)  # AC2 never entered the airspace: it is never removed
    assert not res.metrics.nmac and not res.metrics.ldwc
    assert res.metrics.hmd_m > 10_000.0  # scored only while both flew
    assert np.all(res.states[1][last:, :2] == res.states[1][last, :2])  # no longer flown
    assert res.metrics.afd_by_aircraft[1] == pytest.approx(0.0, abs=1e-6)
    assert res.summary()["flights"]["1"]["exit_t"] == last and res.traffic["nmac"] == 0


def test_an_aircraft_is_not_observed_before_it_enters_nor_after_it_leaves():
    sc = scenario_from_dict({"name": "enter", "duration_s": 300, "logic": "none", "airspace": {"radius_m": 5_000.0},
                             "aircraft": [_ac(1, 0.0, 0.0, 90, (5_000.0, 0.0)),
                                          _ac(2, 0.0, 4_000.0, 180, (0.0, -5_000.0), enter_s=20.0)]})
    w = World(sc, "t")
    seen = []
    while not w.done:
        seen.append((w.k, list(w.flying), [o.target for o in w.observations(1)] if 1 in w.flying else None))
        w.step({})
    assert seen[0][1] == [1] and seen[0][2] == []  # AC2 has not entered
    k2 = next(k for k, fl, _ in seen if 2 in fl)
    assert k2 == 20 and seen[k2][2] == [2]
    gone = next(k for k, fl, _ in seen if 1 not in fl)
    assert 83 <= gone <= 85  # AC1 leaves at 5 km / 60 m/s
    res = w.result()
    assert res.flights[2][0] == 20 and res.states[2][0, 1] == 4_000.0 and res.states[2][19, 1] == 4_000.0


def test_an_mpc_aircraft_entering_mid_run_decides_from_its_entry():
    """An equipped aircraft enters at t = 60 s on a collision course with one flying blind: its
    first decision is its entry's, and it keeps well clear."""
    sc = scenario_from_dict({"name": "enter-mpc", "duration_s": 420, "logic": "mpc",
                             "aircraft": [_ac(1, -20_000.0, 0.0, 90, (40_000.0, 0.0)),
                                          {**_ac(2, 0.0, -20_000.0 + 60 * 60.0, 0, (0.0, 40_000.0), enter_s=60.0),
                                           "equipped": True}]})
    res = run_inprocess(sc)
    assert res.flights[2] == (60, 420)
    assert len(res.solve_times[2]) == 420 - 60 and not res.degraded
    assert not res.metrics.ldwc and res.metrics.hmd_m > 1852.0


def test_enter_and_airspace_are_validated_and_written_back():
    base = _crossing(True)
    d = to_toml_dict(base)
    d["aircraft"][1]["enter_s"] = 400.0
    with pytest.raises(ScenarioError, match="enter_s"):
        scenario_from_dict(d)
    d["aircraft"][1]["enter_s"] = 10.0
    d["airspace"] = {"radius_m": -1.0}
    with pytest.raises(ScenarioError, match="airspace.radius_m"):
        scenario_from_dict(d)
    d["airspace"] = {"radius_m": 10_000.0}
    sc = scenario_from_dict(d)
    assert scenario_from_dict(to_toml_dict(sc)) == sc


# -- the metrics: hand-worked ----------------------------------------------------------------------
def test_a_head_on_pair_10_km_apart_is_in_conflict_within_the_look_ahead_it_can_close_in():
    """Closing at 120 m/s from 10 km: the range reaches DMOD (1219 m) at 73 s; at 60 s it is 2.8 km
    and the modified tau (2800^2 - 1219^2) / (2800 x 120) = 18.9 s <= 35 s; at 30 s it is 6.4 km
    and tau = 51.4 s > 35 s."""
    s, v = np.array([10_000.0, 0.0]), np.array([-120.0, 0.0])
    assert conflicts.predicted_loss(s, v, 0.0, 300.0)
    assert conflicts.predicted_loss(s, v, 0.0, 60.0)
    assert not conflicts.predicted_loss(s, v, 0.0, 30.0)
    assert not conflicts.predicted_loss(s, v, 200.0, 300.0)  # 200 m apart vertically: clear (ZTHR 137 m)
    assert not conflicts.predicted_loss(np.array([10_000.0, 2_000.0]), v, 0.0, 300.0)  # passes 2 km abeam


def test_the_closed_form_matches_the_volume_sampled_along_straight_flight():
    rng = np.random.default_rng(7)
    hits = 0
    for _ in range(400):
        s, v, la = rng.uniform(-25_000, 25_000, 2), rng.uniform(-150, 150, 2), float(rng.uniform(10, 300))
        taus = np.linspace(0.0, la, 4001)
        sampled = bool(horizontal_wcv(s + taus[:, None] * v, np.broadcast_to(v, (taus.size, 2))).any())
        assert bool(conflicts.predicted_loss(s, v, 0.0, la)) == sampled, (s, v, la)
        hits += sampled
    assert 5 <= hits <= 395  # both answers exercised


def test_intervals_merge_short_gaps_and_domino_compares_with_the_same_traffic_off():
    m = np.array([0, 1, 1, 0, 0, 1, 0, 0, 0, 0, 1], dtype=bool)
    assert conflicts.intervals(m) == [(1, 2), (5, 5), (10, 10)]
    assert conflicts.intervals(m, merge_gap=2) == [(1, 5), (10, 10)]
    off = {"conflicts": 4, "conflict_pairs": {"1-2": 2, "3-4": 2}, "ldwc": 2}
    on = {"conflicts": 5, "conflict_pairs": {"1-2": 1, "2-5": 4}, "ldwc": 0}
    d = conflicts.domino(on, off)
    assert d["dep"] == pytest.approx(0.25) and d["domino_pairs"] == ["2-5"] and d["ipr"] == 1.0


def test_a_pair_is_scored_only_while_both_fly():
    T = 11
    p1 = np.zeros((T, 3))
    p2 = np.zeros((T, 3))
    p2[:, 0] = np.arange(T) * 1000.0  # AC2 at AC1's position at sample 0, 10 km away at sample 10
    z = np.zeros((T, 3))
    m = score_run({1: p1, 2: p2}, {1: z, 2: z}, {1: p1, 2: p2}, spans={1: (0, 10), 2: (4, 10)})
    pm = m.pairs["1-2"]
    assert pm.hmd_m == 4000.0 and pm.t_hmd == 4 and not pm.nmac  # not the collision at sample 0
    m = score_run({1: p1, 2: p2}, {1: z, 2: z}, {1: p1, 2: p2}, spans={1: (0, 3), 2: (4, 10)})
    assert m.pairs == {} and m.hmd_m == math.inf


# -- random traffic --------------------------------------------------------------------------------
def test_traffic_is_reproducible_from_its_seed_and_keeps_its_spawn_rule():
    a, info = traffic_scenario(TrafficSpec(200.0, seed=3))
    b, _ = traffic_scenario(TrafficSpec(200.0, seed=3))
    c, _ = traffic_scenario(TrafficSpec(200.0, seed=4))
    assert dump_toml(a) == dump_toml(b) and dump_toml(a) != dump_toml(c)
    assert info["flights"] == len(a.aircraft) and info["entered_at_start"] > 0
    assert any(x.enter_s > 0 for x in a.aircraft) and a.airspace.radius_m == 12 * 1852.0
    flights, _ = draw_flights(TrafficSpec(200.0, seed=3))
    for i, f in enumerate(flights):  # no flight starts within the spawn separation of another
        for g in flights[:i]:
            for t in np.linspace(f.enter_s, f.enter_s + SPAWN_CLEAR_S, 7):
                if g.enter_s <= t <= g.exit_s:
                    (x1, y1), (x2, y2) = f.position(t), g.position(t)
                    assert math.hypot(x1 - x2, y1 - y2) >= SPAWN_SEPARATION_M - 1e-6


def test_the_mean_count_in_the_airspace_is_the_density_times_its_area():
    spec = TrafficSpec(200.0, seed=0)
    counts = []
    for seed in range(12):
        flights, _ = draw_flights(TrafficSpec(200.0, seed=seed))
        for t in (0.0, 300.0, 600.0):
            counts.append(sum(f.enter_s <= t <= f.exit_s for f in flights))
    assert spec.mean_count == pytest.approx(200.0 * math.pi * 144.0 / 10_000.0)
    assert abs(np.mean(counts) - spec.mean_count) < 0.2 * spec.mean_count


def test_the_traffic_command_writes_a_scenario_and_refuses_a_bad_density(tmp_path):
    f = tmp_path / "t.toml"
    p = subprocess.run([str(BIN / "daa"), "traffic", "--densities", "200", "--logic", "mvp", "--emit", str(f)],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    sc = load_scenario(f)
    assert sc.airspace is not None and sc.logic == "mvp" and len(sc.aircraft) > 3
    p = subprocess.run([str(BIN / "daa"), "traffic", "--densities", "0,50"], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "--densities" in p.stderr


def test_the_experiment_compares_each_run_with_the_same_traffic_flown_with_no_logic():
    from daa.traffic import aggregate, markdown, runs_for

    runs = runs_for(["mvp"], densities=[100.0], seeds=2)
    assert sorted({r.logic for r in runs}) == ["mvp", "none"] and len(runs) == 4

    def rec(conf, pairs, ldwc, afd):
        return {"flights": 10, "afd_per_flight_m": afd, "status": "ok",
                "traffic": {"conflicts": conf, "conflict_pairs": pairs, "ldwc": ldwc, "rho_losses": 0, "nmac": 0}}

    recs = {}
    for r in runs:
        if r.logic == "none":
            recs[r.key] = rec(4, {"1-2": 2, "3-4": 2}, 2, 0.0) if r.seed == 0 else rec(2, {"1-2": 2}, 1, 0.0)
        else:
            recs[r.key] = rec(5, {"1-2": 1, "2-5": 4}, 0, 300.0) if r.seed == 0 else rec(2, {"1-2": 2}, 0, 100.0)
    rows = {r["logic"]: r for r in aggregate([(r, recs[r.key]) for r in runs])}
    m = rows["mvp"]
    assert m["dep"]["mean"] == pytest.approx((0.25 + 0.0) / 2)  # (5 - 4) / 4 and (2 - 2) / 2
    assert m["domino_conflicts"]["mean"] == pytest.approx(0.5) and m["ipr"]["mean"] == 1.0
    assert m["conflicts"]["total"] == 7 and m["afd_per_flight_m"]["mean"] == 200.0
    assert rows["none"]["dep"]["mean"] is None  # the base itself
    assert "| mvp | 100 | 2 |" in markdown(list(rows.values()))
