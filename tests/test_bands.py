"""DAIDALUS-style direction bands (agent/bands.py) against hand-worked geometry, and in the paper's grid.

Hand-worked bands of one intruder: own aircraft at the origin flying east at 60 m/s, turning at
1 rad/s (so a turn ends within about a second: the bands are nearly those of instantaneous turns,
and exactly those of the arc given in ``_hand_edges``), a stationary intruder 5000 m away at bearing beta (relative to the own direction),
DTHR = HMD* = 1219.2 m, TTHR = 35 s. Flying straight in direction psi the miss distance is
5000 |sin(psi - beta)| while closing (|psi - beta| < 90 deg), so the directions that keep well clear
are those with |psi - beta| >= asin(1219.2 / 5000) = 14.113 deg. The loss inside the band happens in
the look-ahead: at the band edge tau_mod = a / V, a the along-track distance to the closest point,
so the violation starts at a = 35 s * 60 m/s = 2100 m, reached from a = 5000 cos(14.1 deg) = 4849 m
after 46 s < 55 s (the alerting time) < 75 s (the bands' time).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from agent.bands import BandsLogic, candidate_offsets, conflicts, intruder_paths, kinematic_paths
from agent.logic import LogicSetup
from agent.types import OwnState, Pose, Track
from bus_schemas.logic_settings import BandsSettings
from bus_schemas.well_clear import WellClearParams

V = 60.0
D = 5000.0
EDGE_DEG = math.degrees(math.asin(4000 * 0.3048 / D))  # 14.113


def _setup(umax=math.radians(2.0), heading=0.0):
    return LogicSetup(2, V, Pose(0.0, 0.0, heading), (Pose(60_000.0 * math.cos(heading), 60_000.0 * math.sin(heading),
                                                           heading),), umax, "common", 1.0)


def _free(beta_deg: float) -> tuple[np.ndarray, np.ndarray]:
    s = BandsSettings()
    offsets = candidate_offsets(s.step_hdir_deg)
    times = np.arange(76, dtype=float)
    own_p, own_v = kinematic_paths(0.0, 0.0, 0.0, V, offsets, 1.0, times)
    b = math.radians(beta_deg)
    tr = Track(1, 0.0, D * math.cos(b), D * math.sin(b), 0.0, 0.0)
    int_p, int_v = intruder_paths([tr], 0.0, times)
    c = conflicts(own_p, own_v, int_p, int_v, WellClearParams(DMOD=s.dthr_m, HMD_STAR=s.dthr_m, TAUMOD=s.tthr_s))
    return np.degrees(offsets), ~c[:, 0]


def test_the_candidate_directions_cover_the_circle_once():
    k = np.degrees(candidate_offsets(1.0))
    assert len(k) == 360 and k.min() == pytest.approx(-179.0) and k.max() == pytest.approx(180.0)
    assert 0.0 in k


def _hand_edges(beta_deg: float) -> tuple[float, float]:
    """The band's edges with the turn's arc: after turning through psi (sign s) on a circle of radius
    r = V / omega = 60 m, the aircraft is at (r sin|psi|, s r (1 - cos psi)), and its straight line's
    miss distance is |D sin(beta - psi) + s r (1 - cos psi)|; the band is where that is <= DTHR."""
    r = V / 1.0
    psi = np.radians(np.arange(-179.99, 180.0, 0.01))
    b = math.radians(beta_deg)
    miss = np.abs(D * np.sin(b - psi) + np.sign(psi) * r * (1 - np.cos(psi)))
    inside = np.degrees(psi[(miss <= 4000 * 0.3048) & (np.cos(b - psi) > 0)])
    return float(inside.min()), float(inside.max())


@pytest.mark.parametrize("beta", [0.0, 30.0, -45.0, 60.0])
def test_the_band_of_one_intruder_by_hand(beta):
    deg, free = _free(beta)
    conflict = deg[~free]
    lo, hi = conflict.min(), conflict.max()
    hand_lo, hand_hi = _hand_edges(beta)
    assert lo == pytest.approx(hand_lo, abs=1.0) and hi == pytest.approx(hand_hi, abs=1.0)
    assert hand_lo == pytest.approx(beta - EDGE_DEG, abs=1.5) and hand_hi == pytest.approx(beta + EDGE_DEG, abs=1.5)
    assert len(conflict) == round(hi - lo) + 1  # one band, no holes
    assert free[np.abs(deg - beta) > EDGE_DEG + 1.0].all()


def test_a_head_on_is_resolved_to_the_nearest_edge_and_the_side_is_kept():
    logic = BandsLogic(_setup(), BandsSettings())
    tr = Track(1, 0.0, 6000.0, 0.0, -V, 0.0)  # head-on, 50 s to the closest approach, 6 km
    d = logic.decide(OwnState(0.0, 0.0, 0.0, 0.0, V), [tr])
    assert d.info["status"] == "bands:resolve" and d.info["threats"] == [1]
    assert d.turn_rate == pytest.approx(math.radians(2.0))  # a tie goes left, at the limit
    assert d.info["heading_offset_deg"] > 0
    # one second later, turned left as commanded: the left edge is still the one taken
    d = logic.decide(OwnState(1.0, V, 0.0, math.radians(2.0), V), [Track(1, 1.0, 6000.0 - V, 0.0, -V, 0.0)])
    assert d.turn_rate > 0 and logic.side == 1


def test_a_side_is_kept_unless_the_other_is_better_by_the_preferred_margin():
    logic = BandsLogic(_setup(), BandsSettings())  # persistence 4 s, preferred margin 15 deg
    r = math.radians
    assert logic._choose_side(0.0, {1: (r(20), 0), -1: (r(25), 1)}) == 1 and logic.side_since == 0.0
    logic.side = 1
    assert logic._choose_side(2.0, {1: (r(40), 0), -1: (r(10), 1)}) == 1  # better by 30, but held 4 s
    assert logic._choose_side(5.0, {1: (r(20), 0), -1: (r(10), 1)}) == 1  # after 4 s: better by 10 < 15
    assert logic._choose_side(6.0, {1: (r(30), 0), -1: (r(10), 1)}) == -1  # better by 20 > 15: switched
    assert logic._choose_side(7.0, {-1: (r(90), 1)}) == -1  # its side has no free direction: the other


def test_an_intruder_inside_the_volume_gets_recovery_bands_away_from_it():
    logic = BandsLogic(_setup(), BandsSettings())
    tr = Track(1, 0.0, 800.0, 300.0, -V, 0.0)  # 854 m away, closing: every direction is in violation now
    d = logic.decide(OwnState(0.0, 0.0, 0.0, 0.0, V), [tr])
    assert d.info["status"] == "bands:recovery" and d.info["free_directions"] == 0
    assert d.turn_rate < 0  # it is left of the nose: away from it, to the right


def test_the_route_is_resumed_only_after_the_hysteresis_time():
    s = BandsSettings()
    logic = BandsLogic(_setup(), s)
    logic.decide(OwnState(0.0, 0.0, 0.0, 0.0, V), [Track(1, 0.0, 6000.0, 0.0, -V, 0.0)])
    assert logic.side != 0
    gone = Track(1, 1.0, -20_000.0, 5000.0, -V, 0.0)  # far behind and diverging: the route is free
    statuses = [logic.decide(OwnState(1.0 + k, V * (1 + k), 0.0, 0.1, V),
                             [Track(1, 1.0 + k, gone.x - V * k, gone.y, -V, 0.0)]).info["status"]
                for k in range(int(s.hysteresis_time_s) + 2)]
    n = int(s.hysteresis_time_s)
    assert statuses[:n] == ["bands:hysteresis"] * n and statuses[n] == "bands:route"


def test_settings_are_checked():
    with pytest.raises(ValueError, match="early_alerting_time_s"):
        BandsSettings(alerting_time_s=80.0)
    with pytest.raises(ValueError):
        BandsSettings(dthr_m=-1.0)


@pytest.mark.parametrize("h, v, eq", [(90, 120, "partial"), (135, 140, "all")])
def test_bands_keep_well_clear_in_deterministic_grid_encounters(h, v, eq):
    from daa.runner import run_inprocess
    from world.grid import paper_encounter

    m = run_inprocess(paper_encounter(h, v, eq, logic="bands", policy="common")).metrics
    assert not m.ldwc and not m.nmac and m.hmd_m > 4000 * 0.3048, m
