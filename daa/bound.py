"""The full-information bound: the least additional flight distance any logic could achieve.

For a two-aircraft encounter, the turn rates of every manoeuvring aircraft (both in all-equipped
encounters, the equipped one in partial equipage) over the whole run are chosen at t = 0 with
perfect knowledge and no response delay, subject to

- the world's dynamics exactly (paper §II-A: Euler step of the unicycle, 1 s, constant speed),
- the turn-rate limit, 2 deg/s (paper §IV),
- horizontal separation >= rho at every sample and between samples (``SEPARATION_M``),

and the sum of the aircraft's AFD (domain-notes "Additional flight distance") is minimised. An
aircraft that does not manoeuvre flies its planned trajectory. Each passing side is solved as its
own NLP (CasADi/IPOPT, multiple shooting), and the better is the bound.

Between samples the world moves each aircraft in a straight line, so their relative motion over a
step is a segment of length at most L = dt (v1 + v2). If both ends of such a segment are at least
sqrt(rho^2 + (L/2)^2) from each other's aircraft, every point between is at least rho: the sampled
constraint uses that radius, and the solution is checked afterwards on the exact segments.

The bound is a lower bound on AFD for logics that fly the world's dynamics within the turn limit
and keep rho, up to the solver's local optimality (both sides are tried; IPOPT is a local method).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from bus_schemas.units import NM
from world.engine import MAX_TURN_RATE_RAD_S, planned_trajectory
from world.metrics import additional_flight_distance
from world.scenario import Scenario

SEPARATION_M = 1.8 * NM  # rho, the MPC's separation radius (paper §IV), 3333.6 m
AFD_SMOOTHING_M = 0.1  # m; |d| is minimised as sqrt(d^2 + eps^2) - eps, so the objective is smooth at 0
SIDE_GUESS_OFFSET = 1.1  # initial guess: the pass offset, in rho, split between the manoeuvring aircraft
SIDE_GUESS_WIDTH_S = 150.0  # s; width of the initial guess's lateral bump around the planned CPA
IPOPT_TOL = 1e-8
IPOPT_MAX_ITER = 3000


class BoundError(ValueError):
    """An encounter the bound cannot be computed for; the message says why."""


@dataclass
class SideSolution:
    side: int  # +1 / -1: sign of the intruder's lateral offset at the planned CPA
    status: str
    success: bool
    afd_m: float  # the sum of AFD, recomputed from the trajectories (world.metrics)
    min_sep_m: float  # smallest separation on the exact segments between samples
    u: dict[int, np.ndarray]  # turn rates (T,), rad/s
    xy: dict[int, np.ndarray]  # positions (T+1, 2)
    afd_by_aircraft: dict[int, float]
    solve_s: float


@dataclass
class Bound:
    scenario: str
    afd_m: float
    side: int
    sides: list[SideSolution]
    manoeuvring: list[int]

    def to_dict(self) -> dict:
        return {"scenario": self.scenario, "afd_bound_m": self.afd_m, "side": self.side,
                "manoeuvring": self.manoeuvring, "separation_m": SEPARATION_M,
                "max_turn_rate_deg_s": math.degrees(MAX_TURN_RATE_RAD_S),
                "sides": [{"side": s.side, "status": s.status, "success": s.success, "afd_m": s.afd_m,
                           "min_separation_m": s.min_sep_m, "solve_s": s.solve_s,
                           "afd_by_aircraft": {str(i): float(v) for i, v in s.afd_by_aircraft.items()}}
                          for s in self.sides]}


def segment_min_distance(rel: np.ndarray) -> float:
    """Smallest |r| over the straight segments between consecutive relative positions rel (K, 2)."""
    a, b = rel[:-1], rel[1:]
    d = b - a
    dd = np.einsum("ij,ij->i", d, d)
    tau = np.where(dd > 0, np.clip(-np.einsum("ij,ij->i", a, d) / np.where(dd > 0, dd, 1.0), 0.0, 1.0), 0.0)
    p = a + tau[:, None] * d
    return float(np.sqrt(np.einsum("ij,ij->i", p, p)).min())


def _aircraft(sc: Scenario, moving: set[int] | None = None):
    """(spec, planned positions, manoeuvres?) of each aircraft; ``moving`` restricts who manoeuvres."""
    if len(sc.aircraft) != 2:
        raise BoundError(f"the bound is defined for two-aircraft encounters; {sc.name} has {len(sc.aircraft)}")
    out = []
    T = sc.n_steps
    for a in sc.aircraft:
        plan = planned_trajectory(a.x_m, a.y_m, a.speed, [(w.x_m, w.y_m, w.sigma) for w in a.route], T, sc.dt_s)
        moves = a.equipped and sc.aircraft_logic(a) != "none" and (moving is None or a.id in moving)
        out.append((a, plan, moves))
    if not any(m for _, _, m in out):
        raise BoundError(f"{sc.name}: no aircraft is equipped, so no logic can change the AFD (it is 0)")
    return out


def _straight_route(a, plan: np.ndarray, dt: float) -> bool:
    """True when the planned trajectory is the straight line of the initial heading (paper grid)."""
    k = np.arange(len(plan))[:, None] * dt * a.speed
    line = np.array([a.x_m, a.y_m]) + k * np.array([math.cos(a.sigma), math.sin(a.sigma)])
    return bool(np.abs(line - plan).max() < 1e-6 * max(1.0, float(k[-1, 0])))


def _guess(acs, side: int, dt: float, T: int):
    """Initial guess: each manoeuvring aircraft displaced sideways around the planned CPA, so that
    the intruder passes on ``side``; headings from the displaced positions."""
    (a1, p1, m1), (a2, p2, m2) = acs
    rel = p2 - p1
    kc = int(np.argmin(np.hypot(rel[:, 0], rel[:, 1])))
    v1 = p1[min(kc + 1, T)] - p1[max(kc - 1, 0)]
    v2 = p2[min(kc + 1, T)] - p2[max(kc - 1, 0)]
    vr = v2 - v1
    n = np.array([-vr[1], vr[0]]) / max(np.hypot(*vr), 1e-9)  # left normal of the relative velocity
    t = np.arange(T + 1) * dt
    bump = np.exp(-((t - kc * dt) / SIDE_GUESS_WIDTH_S) ** 2)[:, None]
    share = SIDE_GUESS_OFFSET * SEPARATION_M / (int(m1) + int(m2))
    guess = []
    for (a, p, m), sgn in ((acs[0], -1.0), (acs[1], 1.0)):
        xy = p + (sgn * side * share * bump * n if m else 0.0)
        sig = _headings(a, xy)
        u = np.clip(np.diff(sig) / dt, -MAX_TURN_RATE_RAD_S, MAX_TURN_RATE_RAD_S)
        guess.append((xy, sig, u))
    return guess, n, kc


def solve_side(sc: Scenario, side: int, print_level: int = 0, moving: set[int] | None = None,
               start: "SideSolution | None" = None) -> SideSolution:
    """One passing side's NLP. ``moving``: only these aircraft manoeuvre (default: every equipped
    one). ``start``: a solution to start from instead of the lateral-bump guess."""
    import casadi as ca

    acs = _aircraft(sc, moving)
    dt, T = sc.dt_s, sc.n_steps
    for a, plan, m in acs:
        if not m and not _straight_route(a, plan, dt):
            raise BoundError(f"{sc.name}: aircraft {a.id} does not manoeuvre but its route turns; the bound "
                             "models a non-manoeuvring aircraft on a straight route only")
    guess, n, kc = _guess(acs, side, dt, T)
    if start is not None:
        guess = [(start.xy[a.id], _headings(a, start.xy[a.id]), start.u[a.id]) for a, _, _ in acs]
    umax = MAX_TURN_RATE_RAD_S
    chord = dt * sum(a.speed for a, _, _ in acs)
    r_sample = math.sqrt(SEPARATION_M ** 2 + (chord / 2.0) ** 2)

    opti = ca.Opti()
    pos, us, cost = [], {}, 0
    for (a, plan, m), (gxy, gsig, gu) in zip(acs, guess):
        if not m:
            pos.append(ca.DM(plan))
            continue
        X = opti.variable(T + 1, 3)  # x, y, sigma
        U = opti.variable(T)
        opti.subject_to(X[0, 0] == a.x_m)
        opti.subject_to(X[0, 1] == a.y_m)
        opti.subject_to(X[0, 2] == a.sigma)
        opti.subject_to(X[1:, 0] == X[:-1, 0] + dt * a.speed * ca.cos(X[:-1, 2]))
        opti.subject_to(X[1:, 1] == X[:-1, 1] + dt * a.speed * ca.sin(X[:-1, 2]))
        opti.subject_to(X[1:, 2] == X[:-1, 2] + dt * U)
        opti.subject_to(opti.bounded(-umax, U, umax))
        opti.set_initial(X, np.column_stack([gxy, gsig]))
        opti.set_initial(U, gu)
        end = X[T, 0:2].T - ca.DM(plan[T])
        eps = AFD_SMOOTHING_M
        cost = cost + ca.sqrt(ca.sumsqr(end) + eps * eps) - eps
        pos.append(X[:, 0:2])
        us[a.id] = U
    rel = pos[1] - pos[0]
    opti.subject_to(ca.sum2(rel * rel) >= r_sample ** 2)
    opti.subject_to(side * (rel[kc, 0] * n[0] + rel[kc, 1] * n[1]) >= 0)  # the passing side
    opti.minimize(cost / 1000.0)  # km: a well-scaled objective
    opti.solver("ipopt", {"print_time": False},
                {"print_level": print_level, "tol": IPOPT_TOL, "max_iter": IPOPT_MAX_ITER, "sb": "yes",
                 "mu_strategy": "adaptive"})
    t0 = time.perf_counter()
    try:
        sol = opti.solve()
        status, success = sol.stats()["return_status"], bool(sol.stats()["success"])
        value = sol.value
    except RuntimeError:
        status, success = opti.stats()["return_status"], False
        value = opti.debug.value
    solve_s = time.perf_counter() - t0
    xy, u, afd = {}, {}, {}
    for (a, plan, m), p in zip(acs, pos):
        xy[a.id] = np.asarray(value(p)).reshape(T + 1, 2) if m else plan
        u[a.id] = np.asarray(value(us[a.id])).ravel() if m else np.zeros(T)
        afd[a.id] = additional_flight_distance(xy[a.id], plan)
    ids = [a.id for a, _, _ in acs]
    min_sep = segment_min_distance(xy[ids[1]] - xy[ids[0]])
    return SideSolution(side, status, success and min_sep >= SEPARATION_M * (1 - 1e-9), float(sum(afd.values())),
                        min_sep, u, xy, afd, solve_s)


def _headings(a, xy: np.ndarray) -> np.ndarray:
    """Headings (T+1,) of positions xy (T+1, 2): sigma_k is the direction of step k (the last repeated)."""
    d = np.diff(xy, axis=0)
    sig = np.unwrap(np.concatenate([[a.sigma], np.arctan2(d[1:, 1], d[1:, 0])]))
    return np.concatenate([sig, sig[-1:]])


def _best_of_side(sc: Scenario, side: int, print_level: int) -> SideSolution:
    """A side's NLP from the lateral-bump guess and, when both aircraft manoeuvre, also from each
    one-aircraft solution (the other flying straight): IPOPT is local, and a start that is already
    separated keeps it out of poor local minima. The best converged, separated result is kept."""
    tries = [solve_side(sc, side, print_level)]
    movers = [a.id for a, _, m in _aircraft(sc) if m]
    if len(movers) == 2:
        for j in movers:
            one = solve_side(sc, side, print_level, moving={j})
            if one.success:
                tries.append(solve_side(sc, side, print_level, start=one))
    good = [t for t in tries if t.success]
    best = min(good, key=lambda t: t.afd_m) if good else tries[0]
    best.solve_s = sum(t.solve_s for t in tries)
    return best


def bound(sc: Scenario, print_level: int = 0) -> Bound:
    """Both passing sides solved; the bound is the smaller AFD of the sides that converged and hold rho.
    Raises BoundError if neither does (a failure is never reported as a bound)."""
    acs = _aircraft(sc)
    sides = [_best_of_side(sc, s, print_level) for s in (+1, -1)]
    good = [s for s in sides if s.success]
    if not good:
        raise BoundError(f"{sc.name}: no passing side converged to a separated solution "
                         f"({', '.join(f'side {s.side}: {s.status}, min sep {s.min_sep_m:.1f} m' for s in sides)})")
    best = min(good, key=lambda s: s.afd_m)
    return Bound(sc.name, best.afd_m, best.side, sides, [a.id for a, _, m in acs if m])


# -- many encounters, and each logic's AFD against them ------------------------------------------
BOUNDS_FILE = "bounds.jsonl"


def load_bounds(path) -> dict[str, dict]:
    """The bounds in a ``bounds.jsonl`` (or a folder holding one), by scenario name."""
    import json
    from pathlib import Path

    p = Path(path)
    if p.is_dir():
        p = p / BOUNDS_FILE
    if not p.is_file():
        raise BoundError(f"no bounds file: {p} (make one with `daa bound --out {p.parent}`)")
    out = {}
    for n, line in enumerate(p.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
            out[rec["scenario"]] = rec
        except (ValueError, KeyError, TypeError):
            raise BoundError(f"{p}:{n}: not a bound record") from None
    return out


def compute_bounds(scenarios: list[Scenario], out_dir, echo=None) -> dict[str, dict]:
    """The bound of each scenario, appended to ``out_dir/bounds.jsonl`` as it is found; scenarios
    already there are not solved again. A scenario with no bound (BoundError) is recorded with its
    error, and counted by the caller as a failure."""
    import json
    from pathlib import Path

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / BOUNDS_FILE
    done = load_bounds(path) if path.is_file() else {}
    for sc in scenarios:
        if sc.name in done and "error" not in done[sc.name]:
            continue
        try:
            rec = bound(sc).to_dict()
        except BoundError as err:
            rec = {"scenario": sc.name, "error": str(err)}
        done[sc.name] = rec
        with path.open("a") as f:
            f.write(json.dumps(rec) + "\n")
        if echo:
            echo(f"{sc.name}: " + (f"bound AFD {rec['afd_bound_m']:.1f} m" if "error" not in rec else rec["error"]))
    return {sc.name: done[sc.name] for sc in scenarios}


def afd_ratio(rec: dict, bounds: dict[str, dict]) -> float | None:
    """A run's AFD over the bound of its encounter (None without a bound for it)."""
    b = bounds.get(rec.get("scenario"))
    if not b or "afd_bound_m" not in b or not b["afd_bound_m"] > 0:
        return None
    return float(rec["afd_m"]) / float(b["afd_bound_m"])


def bounds_markdown(recs: list[dict]) -> str:
    lines = ["| encounter | manoeuvring | bound AFD (m) | side | AFD other side (m) | min separation (m) | solve (s) |",
             "|---|---|---|---|---|---|---|"]
    for r in recs:
        if "error" in r:
            lines.append(f"| {r['scenario']} | | no bound: {r['error']} | | | | |")
            continue
        best = next(s for s in r["sides"] if s["side"] == r["side"])
        other = [s for s in r["sides"] if s["side"] != r["side"]]
        o = other[0] if other else None
        other_txt = "" if o is None else (f"{o['afd_m']:.1f}" if o["success"] else f"({o['status']})")
        lines.append(f"| {r['scenario']} | {', '.join(map(str, r['manoeuvring']))} | {r['afd_bound_m']:.1f} | "
                     f"{r['side']:+d} | {other_txt} | {best['min_separation_m']:.1f} | "
                     f"{sum(s['solve_s'] for s in r['sides']):.1f} |")
    return "\n".join(lines)


def _row_of(rec: dict) -> str:
    sp = rec["spec"]
    return f"{sp['delay']}-{'sens' if sp['sensor_errors'] else 'nosens'}-{sp['equipage']}"


def ratio_tables(runs: list[dict], bounds: dict[str, dict]) -> str:
    """Markdown: each logic's mean AFD / bound per row, then per encounter of each row."""
    import statistics as st

    groups: dict[tuple, list[float]] = {}
    for r in runs:
        x = afd_ratio(r, bounds)
        if x is not None:
            groups.setdefault((r["spec"]["logic"], _row_of(r), r["scenario"]), []).append(x)
    per_row: dict[tuple, list[float]] = {}
    for (lg, row, _), xs in groups.items():
        per_row.setdefault((lg, row), []).extend(xs)
    out = ["| logic | row | runs | mean AFD / bound | worst encounter mean |", "|---|---|---|---|---|"]
    for (lg, row), xs in per_row.items():
        worst = max(st.mean(v) for (l2, r2, _), v in groups.items() if (l2, r2) == (lg, row))
        out.append(f"| {lg} | {row} | {len(xs)} | {st.mean(xs):.2f} | {worst:.2f} |")
    out += ["", "| logic | row | encounter | runs | mean AFD / bound |", "|---|---|---|---|---|"]
    for (lg, row, name), xs in groups.items():
        out.append(f"| {lg} | {row} | {name} | {len(xs)} | {st.mean(xs):.2f} |")
    return "\n".join(out)
