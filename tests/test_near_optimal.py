"""The sided MPC's planner (issue 31): the cost "afd", the disk-shaped side rows, and the encounters
it flies against the full-information bound (docs/results/bound/)."""
import json
import math
from pathlib import Path

import numpy as np
import pytest

from agent import passing_side as ps
from agent.mpc import OBJ_SCALE, REJOIN_MIN_M, MpcParams, MpcSolver, afd_weights, default_weights
from agent.sqp import SqpSettings, SqpSolver
from world.grid import paper_encounter

RHO = 1.8 * 1852.0
V = 61.73  # m/s, 120 kt
BOUNDS = Path(__file__).parents[1] / "docs" / "results" / "bound" / "bounds.jsonl"
DATA = Path(__file__).parent / "data" / "mpc_problems.npz"


def _straight_ref(n: int, v: float = V) -> np.ndarray:
    k = np.arange(n + 1.0)
    return np.stack([v * k, np.zeros(n + 1), np.zeros(n + 1)], axis=1)


def test_a_heading_error_costs_the_lag_it_adds_and_an_offset_its_rejoin():
    # Hand-worked: on a straight route, turn to e = 10 deg at once, fly K = 60 steps at e, turn back.
    # Each step at e gains v dt cos(e) along the route: lag v dt K (1 - cos e) ~ v dt K e^2 / 2 (the
    # weights price the second form); the offset left, v dt K sin(e) (the last step's heading is the
    # route's again), costs d^2 / (2 L) when it is rejoined over L.
    n, K, e, L = 120, 60, math.radians(10.0), 20_000.0
    p = MpcParams(horizon=n, disk_constraints=False, cost="afd")
    solver = SqpSolver(p, V, SqpSettings())
    u = np.zeros(n)
    u[0], u[K] = e, -e  # rad/s for 1 s
    weights = afd_weights(p, V, n, L)
    f = solver.objective(np.zeros(3), u, _straight_ref(n), None, weights=weights) / OBJ_SCALE
    d = V * K * math.sin(e)
    smoothing = p.r / OBJ_SCALE * 2 * e * e + p.r / OBJ_SCALE * e * e  # (u1 - u0)^2 + (u_K - u_{K-1})^2 + ...
    expected = V * K * e * e / 2.0 + d * d / (2.0 * L)
    assert f - smoothing == pytest.approx(expected, rel=1e-3)
    lag = V * K * (1.0 - math.cos(e))
    assert V * K * e * e / 2.0 == pytest.approx(lag, rel=0.01)  # the quadratic form of the lag, at 10 deg


def test_the_plan_ends_where_the_route_does():
    p = MpcParams(horizon=300, disk_constraints=False, cost="afd")
    wa, wb, wh = afd_weights(p, V, 100, 0.0)
    assert np.all(wa == 0.0)
    assert np.count_nonzero(wh) == 100 and wh[101:].sum() == 0.0  # steps after the route's end are not scored
    assert np.nonzero(wb)[0].tolist() == [100] and wb[100] == pytest.approx(1.0 / (2.0 * REJOIN_MIN_M))
    # the tracking cost of eq. (2): Q on every step, Q_f on the last, the cross-track share
    wa, wb, wh = default_weights(MpcParams(horizon=10, q=500.0, q_f=800.0, cross_ratio=0.01), V)
    assert wa[3] * OBJ_SCALE == 500.0 and wa[10] * OBJ_SCALE == 800.0 and wb[3] * OBJ_SCALE == pytest.approx(5.0)
    with pytest.raises(ValueError, match="weights need 301 values"):
        SqpSolver(p, V).solve(np.zeros(3), _straight_ref(300), None, weights=(wa, wb, wh))


def test_the_disk_rows_ask_what_the_disk_asks_at_each_along_track_coordinate():
    # |r|^2 = (n.r)^2 + (t.r)^2 >= rho^2: at along-track x the normal offset must be sqrt(rho^2 - x^2),
    # with x taken DISK_ALONG_MARGIN rho closer to the CPA than measured
    m = ps.DISK_ALONG_MARGIN * RHO
    x = np.array([0.0, m, m + 0.6 * RHO, -(m + 0.6 * RHO), m + RHO, 3 * RHO])
    h = ps.disk_offsets(x, RHO, RHO)
    assert h == pytest.approx([RHO, RHO, 0.8 * RHO, 0.8 * RHO, 0.0, 0.0])
    assert ps.disk_offsets(np.array([m + 0.6 * RHO]), RHO, 0.5 * RHO) == pytest.approx([0.4 * RHO])  # a share
    # through side_rows: the own plan passes the intruder's prediction along x, the rows on the band only
    k = np.arange(-100, 101.0)
    own = np.stack([100.0 * k, np.zeros_like(k)], axis=1)
    other = np.zeros_like(own)
    choice = ps.SideChoice(orientation=1, since=0.0, t_hat=np.array([1.0, 0.0]))
    n, off = ps.side_rows(own, other, choice, RHO, shape="disk")
    assert n == pytest.approx([0.0, 1.0])
    band = np.abs(own[:, 0]) <= 1.5 * RHO
    assert np.all(np.isfinite(off[band])) and np.all(np.isnan(off[~band]))
    assert off[100] == pytest.approx(RHO + ps.SIDE_BUFFER)  # at the closest approach: all of rho
    assert np.all(off[band] <= RHO + ps.SIDE_BUFFER + 1e-9)


def _stored_problem(i: int):
    z = np.load(DATA)
    meta = json.loads(str(z["meta"]))[i]
    p = {k: z[f"{i}/{k}"] for k in ("x0", "ref", "intruders", "normals", "offsets", "fixed_u", "warm_u")}
    return p, MpcParams(**{**meta["params"], "cost": "afd"}), meta["speed"]


@pytest.mark.parametrize("i", [0, 7, 20])
def test_both_solvers_find_the_same_optimum_of_the_afd_cost(i):
    # IPOPT (agent/mpc.py) takes the same per-step weights as the fast path: on stored problems with
    # side rows, the SQP solved to convergence in every turn rate costs no more than IPOPT's optimum
    p, params, speed = _stored_problem(i)
    weights = afd_weights(params, speed, params.horizon, 20_000.0)
    args = (p["x0"], p["ref"], p["intruders"], p["normals"] if len(p["normals"]) else None,
            p["offsets"] if len(p["offsets"]) else None)
    fixed = p["fixed_u"] if len(p["fixed_u"]) else None
    ip = MpcSolver(params, speed).solve(*args, fixed_u=fixed, init_u=p["warm_u"], weights=weights)
    sq_solver = SqpSolver(params, speed, SqpSettings(max_iter=60, step_tol_deg=1e-4, block_len=1))
    sq = sq_solver.solve(*args, fixed_u=fixed, init_u=p["warm_u"], weights=weights)
    assert ip.success and sq.success
    f_ip = sq_solver.objective(p["x0"], ip.u, *args[1:], weights=weights)
    assert sq.cost <= f_ip * (1.0 + 1e-3) + 1e-3 * OBJ_SCALE


def _bound(name: str) -> float:
    for line in BOUNDS.read_text().splitlines():
        b = json.loads(line)
        if b["scenario"] == name:
            return b["afd_bound_m"]
    raise KeyError(name)


@pytest.mark.slow
@pytest.mark.parametrize("track,speed,equipage", [(90, 120, "partial"), (180, 140, "all")])
def test_the_planner_flies_within_1_3_times_the_full_information_bound(track, speed, equipage):
    from daa.runner import run_inprocess

    sc = paper_encounter(track, speed, equipage, delay="auto")
    m = run_inprocess(sc).metrics
    assert not m.ldwc and not m.nmac and m.hmd_m >= RHO
    assert m.afd_m <= 1.3 * _bound(sc.name)


def test_a_swing_is_a_run_of_consecutive_reversals_of_the_turn_rate_change():
    from world.metrics import longest_swing

    d = math.radians(1.0)
    # +0.17 / -1.83 deg/s alternating (the swing of issue 31): every change is 2 deg/s and reverses
    swing = np.radians([0.17, -1.83] * 4)
    assert longest_swing(swing) == 6  # 7 changes, 6 reversals in a row
    assert longest_swing(np.radians([0.0, 1.0, 2.0, 2.0, 1.0, 0.0])) == 0  # a turn in and out: no reversal
    # reversals of changes below 1 deg/s do not count, and a pause ends the run
    assert longest_swing(np.array([0.0, 0.9 * d, 0.0, 0.9 * d, 0.0])) == 0
    assert longest_swing(np.array([0.0, 2 * d, 0.0, 2 * d, 2 * d, 0.0, 2 * d])) == 2


def test_a_neighbours_share_is_measured_against_its_route_line():
    from agent.mpc_logic import on_route_line
    from agent.types import Pose

    # route into (10 km, 0) heading east: a neighbour 300 m north of it, at x = 2, 4 km, is at
    # (2, 0) and (4, 0) km at the same progress; its sensed position's error along the route stays
    wp = Pose(10_000.0, 0.0, 0.0)
    xy = np.array([[2000.0, 300.0], [4000.0, 300.0], [6000.0, -50.0]])
    assert on_route_line(xy, wp) == pytest.approx(np.array([[2000.0, 0.0], [4000.0, 0.0], [6000.0, 0.0]]))
    # a route line at 90 deg (north) through (0, 5 km)
    wp = Pose(0.0, 5000.0, math.pi / 2)
    assert on_route_line(np.array([[120.0, 1000.0]]), wp) == pytest.approx(np.array([[0.0, 1000.0]]))


@pytest.mark.slow
def test_an_equipped_head_on_pair_splits_the_avoidance_evenly_despite_sensor_errors():
    # 180 deg / 120 kt, both equipped, sensor errors, seed 2: with the share rows against the other's
    # intent path from its present pose, AC1 flew 59 m and AC2 421 m of the pair's 480 m (one aircraft
    # did nearly all; docs/results/near-optimal/). Against the other's route line both do about half.
    from daa.runner import run_inprocess

    sc = paper_encounter(180, 120, "all", delay="auto", sensor_errors=True, seed=2)
    m = run_inprocess(sc).metrics
    assert not m.ldwc and not m.nmac and m.hmd_m >= RHO
    a, b = sorted(m.afd_by_aircraft.values())
    assert a >= 0.75 * b
    assert m.afd_m <= 1.5 * _bound(sc.name)


class _SilencedAfter:
    """A bus through which one agent's intents stop after a time (its plans go missing)."""

    def __init__(self, bus, run: str, ac_id: int, world, t_stop: float):
        from bus_schemas import keys

        self._bus, self._key, self._world, self._t_stop = bus, keys.intent(run, ac_id), world, t_stop

    def __getattr__(self, name):
        return getattr(self._bus, name)

    def publish(self, key: str, payload: bytes) -> None:
        if key == self._key and self._world.t >= self._t_stop:
            return
        self._bus.publish(key, payload)


def _pair_with_silent_plans(t_stop: float | None):
    """180 deg / 120 kt, both equipped: AC1's intents stop reaching anyone at t_stop (None: never).
    The composition of daa.runner, with AC1's agent on the silencing bus; its own decisions go on."""
    from agent.node import AgentNode
    from bus_schemas.bus import InMemoryBus
    from world.engine import World
    from world.node import WorldNode

    sc = paper_encounter(180, 120, "all", delay="auto")
    bus = InMemoryBus()
    world = World(sc, "r")
    wnode = WorldNode(bus, world)
    silent = bus if t_stop is None else _SilencedAfter(bus, "r", 1, world, t_stop)
    agents = {1: AgentNode(silent, "r", 1), 2: AgentNode(bus, "r", 2)}
    wnode.send_configs()
    try:
        while not world.done:
            wnode.tick()
            wnode.advance()
    finally:
        for a in agents.values():
            a.close()
        wnode.close()
        bus.close()
    return world.result().metrics


@pytest.mark.slow
def test_a_neighbour_whose_plans_go_missing_is_given_way_to_as_an_unequipped_one():
    # Both equipped, head-on: each does about half. AC1's intents stop at t = 60 s, before either has
    # turned much: AC2 no longer flies against AC1's last plan (agent.core.PLAN_MAX_AGE_S) but gives
    # way to it with the full rho against its intent path, while AC1 still does its share: the pair
    # stays well clear, and AC2 takes on more than its half.
    m0 = _pair_with_silent_plans(None)
    m = _pair_with_silent_plans(60.0)
    assert not m.ldwc and not m.nmac and m.hmd_m >= RHO
    assert m.afd_by_aircraft[2] > 1.3 * m0.afd_by_aircraft[2]
