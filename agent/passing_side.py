"""Choosing a passing side per intruder, and keeping it.

Eq. (2) as printed has no notion of side: its separation constraint is a non-convex disk, and a
warm-started solver can settle on flying alongside the intruder (see domain-notes, "Passing side").
This module picks the side once per conflict and turns it into straight-line (half-plane)
constraints that the MPC adds to eq. (2).

Geometry, in the relative frame r = p_own - p_intruder: at the closest approach r is normal to the
relative velocity, so the side is the sign of r along the normal n of the relative track. The
constraint ``n . r_k >= rho + SIDE_BUFFER`` is applied at the steps where the planned along-track
coordinate ``t . r_k`` lies within ``rho + WINDOW_MARGIN`` of the closest approach (the only steps
where the disk can be entered), and, while the closest approach is still beyond the horizon, at the
last step (so the plan cannot push the conflict out of sight instead of resolving it).

Rules (ours, after the measurements in domain-notes):
- head-on (tracks within HEAD_ON_DEG of opposite): pass so that the own aircraft turns right, so
  two equipped aircraft turn the same way;
- otherwise the give-way aircraft passes behind the other; with both equipped, the stand-on one
  passes in front. Give way = the other aircraft is on your right (rules of the air, ICAO Annex 2
  3.2.2.3); if both or neither see the other on the right, the higher id gives way.
Both aircraft evaluate the same rule on the same pair geometry, so their sides agree.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from bus_schemas.logic_settings import FUNNEL_RHO, FUNNEL_RHO_EQUIPPED

DETECT_MARGIN = 300.0  # m: conflict starts when the reference comes within rho + this (domain-notes)
RELEASE_MARGIN = 600.0  # m: conflict ends when the reference stays beyond rho + this (hysteresis)
WINDOW_MARGIN = 0.5  # fraction of rho added to the along-track band of active side rows (ours)
SIDE_BUFFER = 30.0  # m beyond rho: absorbs 1 s discretisation between samples (ours)
HEAD_ON_DEG = 160.0  # track difference above which a conflict is treated as head-on (ours)
# Length of the entry funnel, in rho, before the band, against an intruder that publishes no plan
# and against one that does: the MPC settings funnel_rho / funnel_rho_equipped, whose defaults and
# their measurements are in bus_schemas.logic_settings.
FUNNEL = FUNNEL_RHO
FUNNEL_EQUIPPED = FUNNEL_RHO_EQUIPPED
DETECT_HORIZON_FACTOR = 2.0  # conflicts are detected on predictions extended straight to this x N (ours)
DISK_ALONG_MARGIN = 0.1  # of rho: the "disk" rows' allowance for the along-track coordinate's change (ours)
# A conflict starts on the two aircraft's plans when they pass within this share of rho (ours:
# agent.mpc_logic plan_conflicts; at rho itself, the paper's 45 deg encounters with sensor errors
# started a second conflict after the first, 200-300 m of extra AFD; dense traffic had pairs whose
# plans passed 500 m apart, unseen on their intent paths)
PLAN_CONFLICT = 0.5
INFEASIBLE_SLACK = 50.0  # m of side slack in the band above which the kept side counts as infeasible (ours)


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.hypot(v[0], v[1]))
    return v / n if n > 1e-9 else np.array([1.0, 0.0])


def _left_normal(v: np.ndarray) -> np.ndarray:
    return np.array([-v[1], v[0]])


def gives_way(own_xy, own_vel, other_xy, other_vel, own_id: int, other_id: int) -> bool:
    """True if the own aircraft gives way to the other (it has the other on its right)."""
    def on_right(p, v, q):
        d = np.asarray(q, float) - np.asarray(p, float)
        return float(v[0] * d[1] - v[1] * d[0]) < 0.0  # cross(v, d) < 0: d is clockwise of v

    mine = on_right(own_xy, own_vel, other_xy)
    theirs = on_right(other_xy, other_vel, own_xy)
    if mine != theirs:
        return mine
    return own_id > other_id


@dataclass
class SideChoice:
    orientation: int  # +1: r on the left of the relative track, -1: on the right
    since: float  # time the side was chosen
    t_hat: np.ndarray  # unit relative track at the choice, kept fixed: a stable half-plane
    cooperative: bool = False  # chosen by the pair rule, knowing the other publishes its plan
    adopted: bool = False  # taken from the other aircraft's announcement (coordination, agent.mpc_logic)
    by_plan: bool = False  # started, and ended, on the two aircraft's plans rather than their intent paths


def extend_straight(traj: np.ndarray, factor: float) -> np.ndarray:
    """A (K, 2+) trajectory continued straight with its last step, to factor x its length."""
    n_more = int(round((factor - 1.0) * (len(traj) - 1)))
    if n_more <= 0:
        return traj[:, :2]
    step = traj[-1, :2] - traj[-2, :2]
    out = np.empty((len(traj) + n_more, 2))
    out[:len(traj)] = traj[:, :2]
    out[len(traj):] = traj[-1, :2] + np.arange(1, n_more + 1)[:, None] * step
    return out


def closest_approach(own: np.ndarray, other: np.ndarray) -> tuple[int, float]:
    """Index and distance of the closest sample pair of two (K, 2+) trajectories."""
    d = np.hypot(own[:, 0] - other[:, 0], own[:, 1] - other[:, 1])
    k = int(np.argmin(d))
    return k, float(d[k])


def relative_track(own: np.ndarray, other: np.ndarray, k: int) -> np.ndarray:
    """Unit relative velocity (own - other) around sample k."""
    k1 = min(k + 1, len(own) - 1)
    k0 = k1 - 1
    return _unit((own[k1, :2] - own[k0, :2]) - (other[k1, :2] - other[k0, :2]))


def choose_orientation(own_ref: np.ndarray, other: np.ndarray, k: int, give_way: bool,
                       head_on_deg: float = HEAD_ON_DEG) -> int:
    """Side (+1 left / -1 right of the relative track) by the head-on and give-way rules."""
    k1 = min(k + 1, len(own_ref) - 1)
    k0 = k1 - 1
    v_own = own_ref[k1, :2] - own_ref[k0, :2]
    v_oth = other[k1, :2] - other[k0, :2]
    t_hat = relative_track(own_ref, other, k)
    n_left = _left_normal(t_hat)
    cosang = float(np.dot(_unit(v_own), _unit(v_oth)))
    if cosang <= math.cos(math.radians(head_on_deg)):
        want = -_left_normal(_unit(v_own))  # own ends up to its own right: a right turn
    elif give_way:
        want = -v_oth  # behind the other: r . v_other < 0
    else:
        want = v_own  # stand-on passes in front: r . v_own > 0
    return 1 if float(np.dot(n_left, want)) >= 0.0 else -1


def side_rows(plan: np.ndarray, other: np.ndarray, choice: SideChoice, rho: float,
              window_margin: float = WINDOW_MARGIN, buffer: float = SIDE_BUFFER, funnel: float = None,
              required: float | None = None, shape: str = "band") -> tuple[np.ndarray, np.ndarray]:
    """Normal (2,) and per-step offsets (K,) (NaN = inactive) for the chosen side.

    ``plan`` is the own trajectory the window is measured on (the previous plan, shifted, or the
    reference); ``other`` the intruder prediction, both (K, 2+). ``shape``: "band", the full offset
    wherever the along-track coordinate is within the band, with the entry funnel before it;
    "disk", the offset the disk itself asks at that along-track coordinate (``disk_offsets``).
    """
    funnel = FUNNEL if funnel is None else funnel
    t_hat = choice.t_hat
    n = choice.orientation * _left_normal(t_hat)
    rel = plan[:, :2] - other[:, :2]
    along = rel @ t_hat
    band = rho * (1.0 + window_margin)
    offsets = np.full(len(plan), np.nan)
    active = np.abs(along) <= band
    need = (rho if required is None else required) + buffer
    if shape == "disk":
        offsets[active] = disk_offsets(along[active], rho, need - buffer) + buffer
        return n, offsets
    offsets[active] = need
    # The funnel before the band: the required offset grows linearly from 0 to rho over
    # FUNNEL_LENGTH of relative approach, so a slow encounter starts turning early and gently
    # instead of finding the band unreachable when it enters the horizon.
    funnel_len = rho * funnel
    ramp = (along >= -band - funnel_len) & (along < -band)
    offsets[ramp] = need * (along[ramp] + band + funnel_len) / funnel_len
    return n, offsets


def disk_offsets(along: np.ndarray, rho: float, required: float) -> np.ndarray:
    """The offset along the side's normal that keeps |r| >= rho where the along-track coordinate of
    r is ``along``: |r|^2 = (n.r)^2 + (t.r)^2, so n.r >= sqrt(rho^2 - (t.r)^2), scaled to the share
    ``required`` / rho of it. ``along`` is measured on the previous plan, so it is taken
    DISK_ALONG_MARGIN x rho closer to the closest approach than measured: the next plan's along-track
    coordinate differs from the previous one's by the lag it adds or removes, a few metres a step."""
    x = np.maximum(np.abs(along) - DISK_ALONG_MARGIN * rho, 0.0)
    return required * np.sqrt(np.maximum(1.0 - (x / rho) ** 2, 0.0))


def band_slack(side_slack_m: np.ndarray, offsets: np.ndarray, rho: float, buffer: float = SIDE_BUFFER) -> float:
    """The largest side slack (m) of a plan at the steps of the band (``side_rows``: where the full
    offset is asked, the only steps where the disk can be entered), 0 with no band step in the
    horizon. ``side_slack_m``: per step 1..N, ``offsets``: per step 0..N. The funnel's rows before
    the band only shape the approach: a plan that cannot meet them yet still keeps rho."""
    band = offsets[1:] >= rho + buffer  # NaN (no row) compares False
    return float(side_slack_m[band].max()) if band.any() else 0.0


class PassingSideMemory:
    """Per-intruder side choices with hysteresis (start, keep, release)."""

    def __init__(self, rho: float):
        self.rho = rho
        self.choices: dict[int, SideChoice] = {}

    def update(self, t: float, intruder_id: int, own_ref: np.ndarray, other: np.ndarray,
               give_way: bool, rel_now: np.ndarray | None = None, cooperative: bool = False,
               plans: tuple[np.ndarray, np.ndarray] | None = None) -> SideChoice | None:
        """Start, keep or end the conflict with one intruder.

        ``own_ref`` and ``other`` are the unmodified intent paths (own route reference, the
        intruder's Dubins intent), not the plans: they do not react to either aircraft's
        avoidance, so both aircraft of a pair see the same conflict start and end, and an
        avoidance that works does not end its own conflict. ``rel_now`` = p_own - p_intruder now.
        ``cooperative``: the intruder publishes its plan (it is equipped), so ``give_way`` is the
        pair rule's. A side chosen before that was known is chosen again by the pair rule when the
        first plan arrives: until then both aircraft of an equipped pair took the other for
        unequipped, and both gave way (passed behind each other: sides that disagree).
        ``plans``: the own plan and the intruder's predicted plan, (K, 2+) each, or None. A loss of
        rho ahead on them that the intent paths do not show (the aircraft have left their routes, as
        in dense traffic) starts a conflict on them, which ends when they separate
        (``SideChoice.by_plan``). Within PLAN_CONFLICT x rho only: the plans of a pair avoiding each
        other pass at rho + SIDE_BUFFER, and with sensor errors a pair just passed started again.
        """
        k, d = closest_approach(own_ref, other)
        kp, dp = closest_approach(*plans) if plans is not None else (0, math.inf)
        choice = self.choices.get(intruder_id)
        if choice is not None:
            # a conflict on the plans ends on them (on the intent paths when no plan is given)
            if self._passed(choice, rel_now) or (dp if choice.by_plan and plans is not None else d) \
                    > self.rho + RELEASE_MARGIN:
                del self.choices[intruder_id]
                return None
            if cooperative and not choice.cooperative:
                if choice.by_plan:
                    choice = self._choose(intruder_id, t, plans[0], plans[1], kp, give_way, cooperative, True)
                else:
                    choice = self._choose(intruder_id, t, own_ref, other, k, give_way, cooperative)
            return choice
        if d < self.rho + DETECT_MARGIN and k < len(own_ref) - 1:
            choice = self._choose(intruder_id, t, own_ref, other, k, give_way, cooperative)
        elif dp < PLAN_CONFLICT * self.rho and 0 < kp < len(plans[0]) - 1:
            choice = self._choose(intruder_id, t, plans[0], plans[1], kp, give_way, cooperative, True)
        if choice is not None and self._passed(choice, rel_now):  # a conflict already passed is not
            del self.choices[intruder_id]  # started: it would end at the next tick and start at the one after
            return None
        return choice

    def _passed(self, choice: SideChoice, rel_now: np.ndarray | None) -> bool:
        return rel_now is not None and float(np.dot(rel_now, choice.t_hat)) > self.rho * (1.0 + WINDOW_MARGIN)

    def _choose(self, intruder_id, t, own_ref, other, k, give_way, cooperative, by_plan=False) -> SideChoice:
        choice = SideChoice(choose_orientation(own_ref, other, k, give_way), t,
                            relative_track(own_ref, other, k), cooperative, by_plan=by_plan)
        self.choices[intruder_id] = choice
        return choice

    def flip(self, intruder_id: int, t: float) -> None:
        c = self.choices[intruder_id]
        self.choices[intruder_id] = replace(c, orientation=-c.orientation, since=t)
