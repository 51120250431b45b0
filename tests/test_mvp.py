"""BlueSky's MVP resolver (agent/mvp.py) against hand-worked geometry, and in the paper's grid.

Hand-worked, R = ZONER * RFACH = 1.8 NM * 1.01 = 3366.936 m, own aircraft at the origin flying
north at 60 m/s:

- Head-on: intruder 12 km north flying south at 60 m/s. drel = (0, 12000), vrel = (0, -120),
  tcpa = 100 s, dcpa = 0: BlueSky's exception takes dcpa = 10 m perpendicular, (10, 0). dist > R, so
  erratum = cos(asin(R/12000) - asin(10/12000)) = 0.960065 and the own change is
  -(R/erratum - 10) * (10, 0) / (100 * 10) = (-34.970, 0) m/s: the new track is 30.235 deg left.
- 90 deg crossing: intruder at (6000, 6500) m flying west at 60 m/s. vrel = (-60, -60),
  tcpa = (6000*60 + 6500*60) / 7200 = 104.1667 s, dcpa = (-250, 250), |dcpa| = 353.553 m,
  dist = 8845.903 m, erratum = cos(asin(R/dist) - asin(353.553/dist)) = 0.939205, and the own change
  is -(R/erratum - 353.553) / (104.1667 * 353.553) * (-250, 250) = (21.935, -21.935) m/s: away from
  where the intruder will be (north-west of it), a new track of 29.953 deg right.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from agent.logic import LogicSetup
from agent.mvp import MvpLogic, conflict, resolution_dv
from agent.types import OwnState, Pose, Track
from bus_schemas.logic_settings import MvpSettings

R = 1.8 * 1852.0 * 1.01
V = 60.0
NORTH = math.pi / 2


def _logic():
    setup = LogicSetup(2, V, Pose(0.0, 0.0, NORTH), (Pose(0.0, 60_000.0, NORTH),), math.radians(2.0), "common", 1.0)
    return MvpLogic(setup, MvpSettings())


def test_the_head_on_resolution_by_hand():
    own_v = np.array([0.0, V])
    tr = Track(1, 0.0, 0.0, 12_000.0, 0.0, -V)
    tcpa, drel, vrel = conflict((0.0, 0.0), own_v, tr, 1.8 * 1852.0, 120.0)
    assert tcpa == pytest.approx(100.0)
    dv = -resolution_dv(drel, vrel, tcpa, R)
    assert dv == pytest.approx([-34.970, 0.0], abs=1e-3)
    assert math.degrees(math.atan2(dv[0], V + dv[1])) == pytest.approx(-30.235, abs=1e-3)  # 30.235 deg left
    d = _logic().decide(OwnState(0.0, 0.0, 0.0, NORTH, V), [tr])
    assert d.turn_rate == pytest.approx(math.radians(2.0)) and d.info["status"] == "mvp:resolve"  # left, at the limit


def test_the_90_degree_crossing_resolution_by_hand():
    tr = Track(1, 0.0, 6000.0, 6500.0, -V, 0.0)
    tcpa, drel, vrel = conflict((0.0, 0.0), np.array([0.0, V]), tr, 1.8 * 1852.0, 120.0)
    assert tcpa == pytest.approx(104.1667, abs=1e-4)
    dv = -resolution_dv(drel, vrel, tcpa, R)
    assert dv == pytest.approx([21.935, -21.935], abs=1e-3)
    assert math.degrees(math.atan2(dv[0], V + dv[1])) == pytest.approx(29.953, abs=1e-3)  # right
    d = _logic().decide(OwnState(0.0, 0.0, 0.0, NORTH, V), [tr])
    assert d.turn_rate == pytest.approx(-math.radians(2.0))


def test_detection_and_the_return_to_the_route():
    logic = _logic()
    far = Track(1, 0.0, 0.0, 40_000.0, 0.0, -V)  # CPA 333 s ahead, it enters the zone after 305 s > 120 s
    assert conflict((0.0, 0.0), np.array([0.0, V]), far, 1.8 * 1852.0, 120.0) is None
    abeam = Track(1, 0.0, 5000.0, 0.0, 0.0, V)  # flying alongside, 5 km east: never closer
    assert conflict((0.0, 0.0), np.array([0.0, V]), abeam, 1.8 * 1852.0, 120.0) is None
    d = logic.decide(OwnState(0.0, 0.0, 0.0, NORTH, V), [far])
    assert d.info["status"] == "mvp:route" and d.turn_rate == pytest.approx(0.0)
    # in resolution, then resolved before its CPA: holds its track; past the CPA and clear: back to route
    d = logic.decide(OwnState(1.0, 0.0, 0.0, NORTH, V), [Track(1, 1.0, 0.0, 12_000.0, 0.0, -V)])
    assert d.info["status"] == "mvp:resolve" and logic.resolving == {1}
    d = logic.decide(OwnState(2.0, -2000.0, 0.0, NORTH, V), [Track(1, 2.0, 3000.0, 11_000.0, 0.0, -V)])
    assert d.info["status"] == "mvp:hold" and d.turn_rate == 0.0
    d = logic.decide(OwnState(3.0, -2000.0, 6000.0, NORTH, V), [Track(1, 3.0, 3000.0, 2000.0, 0.0, -V)])
    assert d.info["status"] == "mvp:route" and logic.resolving == set()
    assert d.turn_rate == pytest.approx(-math.radians(2.0))  # direct to its waypoint: east of it, a right turn


def test_mvp_keeps_well_clear_in_the_deterministic_grid_rows():
    from daa.runner import run_inprocess
    from world.grid import paper_encounter

    for h, v in ((90, 120), (180, 140)):
        for eq in ("partial", "all"):
            m = run_inprocess(paper_encounter(h, v, eq, logic="mvp", policy="common")).metrics
            assert not m.ldwc and not m.nmac and m.hmd_m >= 1.8 * 1852.0, (h, v, eq, m)
