"""Short end-to-end encounters through the whole in-process stack (bus, codec, world, agents)."""
import pytest

from daa.runner import run_inprocess
from world.grid import paper_encounter

pytestmark = pytest.mark.slow  # the quick tier (-m "not slow") leaves these out: docs/contributing.md

RHO = 1.8 * 1852.0
# The entry funnel is a parameter of the band-shaped side rows (agent/passing_side.py side_rows); the
# disk-shaped rows of the default planner have none. BEFORE_31: the planner the funnel was tuned on
# (eq. (2)'s tracking cost, the paper's 120 s horizon, band rows).
BEFORE_31 = {"cost": "track", "horizon": 120, "side_shape": "band", "sqp_block_far": 0}


@pytest.mark.parametrize("track,equipage", [(180, "partial"), (90, "all")])
def test_short_encounter_keeps_separation(track, equipage):
    sc = paper_encounter(track, 120, equipage, delay="auto", t_cpa=150.0, duration=260.0)
    res = run_inprocess(sc)
    m = res.metrics
    assert not m.ldwc and not m.nmac
    assert m.hmd_m >= 0.98 * RHO  # the soft constraint holds to within 2 %
    assert m.afd_m > 0.0  # it did manoeuvre
    assert not [e for e in res.events if e["kind"] == "command_missed"]


def test_unequipped_pair_collides():
    # the same geometry with nobody equipped: planned HMD 0, so the metrics must see the NMAC
    sc = paper_encounter(90, 120, "partial", logic="none", t_cpa=100.0, duration=150.0)
    m = run_inprocess(sc).metrics
    assert m.nmac and m.ldwc and m.hmd_m < 100.0
    assert m.afd_m == pytest.approx(0.0, abs=1e-6)


@pytest.mark.parametrize("track,delay,t_cpa", [(45, "auto", 150.0), (135, "quick", 200.0)])
def test_equipped_pair_in_conflict_from_the_first_tick_keeps_separation(track, delay, t_cpa):
    # Conflict detected at t = 0, before either aircraft has the other's plan. Both used to give way
    # (both passed behind the other) and kept those sides: HMD 6 m and 14 m, NMACs.
    sc = paper_encounter(track, 120, "all", delay=delay, t_cpa=t_cpa, duration=t_cpa + 200.0)
    m = run_inprocess(sc).metrics
    assert not m.ldwc and not m.nmac
    assert m.hmd_m >= 0.98 * RHO


def test_a_longer_entry_funnel_starts_the_avoidance_earlier():
    # logic parameter funnel_rho (agent.passing_side.FUNNEL, default 3), against an intruder
    # without a plan: the side rows' required offset ramps up over funnel_rho * rho of relative
    # approach before the band around the CPA
    import numpy as np

    first, afd = {}, {}
    for f in (1.0, 5.0):
        sc = paper_encounter(90, 120, "partial", delay="auto", logic_settings={**BEFORE_31, "funnel_rho": f})
        res = run_inprocess(sc)
        m = res.metrics
        assert not m.ldwc and not m.nmac and m.hmd_m >= 0.98 * RHO
        turning = np.nonzero(np.abs(res.applied[2]) > 1e-9)[0]  # AC2, the equipped one
        first[f], afd[f] = int(turning[0]), m.afd_m
    assert first[5.0] < first[1.0] - 20  # seconds earlier
    assert afd[5.0] < afd[1.0]


def test_a_side_the_funnel_cannot_meet_yet_is_not_switched():
    # 90 deg / 120 kt, AC2 equipped, sensor errors, seed 8: at the tick AC2 chooses to pass behind,
    # the 3-rho funnel's first rows cannot be met. Judged by all its rows, the side counted as
    # infeasible and was switched at once (t = 87 s): AFD 4200 m instead of 2093. The band, where rho
    # is kept, was within reach: by it, the side is kept.
    switches = []

    def on_step(world, decisions):
        d = decisions.get(2)
        if d is not None and d.info.get("side_switch"):
            switches.append(world.t)

    sc = paper_encounter(90, 120, "partial", delay="auto", sensor_errors=True, seed=8, logic_settings=BEFORE_31)
    m = run_inprocess(sc, on_step=on_step).metrics
    assert switches == []
    assert not m.ldwc and not m.nmac and m.hmd_m >= 0.98 * RHO
    assert m.afd_m < 3000.0


def test_the_funnel_against_an_equipped_intruder_is_its_own_parameter():
    # funnel_rho binds against an intruder that publishes no plan, funnel_rho_equipped against one
    # that does. Both aircraft equipped, closest approach 300 s ahead: the plans are exchanged long
    # before the conflict is detected (240 s ahead), so funnel_rho never binds.
    def afd(params):
        return run_inprocess(paper_encounter(90, 120, "all", delay="auto", duration=420.0,
                                             logic_settings={**BEFORE_31, **params})).metrics.afd_m

    base = afd({})
    assert afd({"funnel_rho": 8.0}) == base
    assert afd({"funnel_rho_equipped": 5.0}) != base


def test_a_bad_funnel_is_refused_by_name():
    from world.scenario import ScenarioError

    with pytest.raises(ScenarioError, match="funnel_rho"):  # at load, before any run
        paper_encounter(90, 120, "partial", duration=5.0, logic_settings={"funnel_rho": -1.0})
