"""ACAS Xu stand-in logic: the public research networks as a horizontal DAA logic.

Same interface as ``agent.mpc_logic.MpcLogic``: estimator output in, one turn-rate command out,
once a second. The networks are the 45 ``ACASXU_run2a_X_Y`` files described in the README of the
network folder (referred to below as "README"); they are an early research prototype that
compresses the ACAS Xu score tables, not the certified logic.

One decision (one call of :meth:`AcasXuLogic.decide`, 1 Hz):

1. For each intruder track (the aircraft's own estimate: noisy position and velocity) the five
   network inputs come from :func:`agent.acasxu.geometry.acas_inputs`.
2. The network is ``X_Y`` with X = previous advisory of THIS logic + 1 (it starts at COC) and
   Y = ``tau_index`` + 1 (README "File indices X and Y"; tau index 0 = co-altitude, which is the
   paper's encounter). The same previous-advisory network is used for every intruder.
3. Several intruders: the per-intruder score vectors are combined (``AcasXuConfig.multi_threat``):

   * ``"sum"`` (default): the scores are summed over the intruders whose estimated range is below
     :data:`CONSIDERATION_RANGE_M`, and the advisory is the argmin of the sum. This is a simple
     cost fusion in the spirit of ACAS X's multi-threat logic: every score is a cost (lower is
     better, README), so the sum is the cost of an advisory against all intruders at once. A
     distant, harmless intruder adds a small, nearly advisory-independent offset (its COC score is
     about 1.4 lower than its alert scores), which slightly biases the sum towards COC. When two
     intruders ask for opposite turns the sum can be lowest at COC, i.e. the aircraft flies on
     towards both (seen with the research networks: one head-on at 5 km asking strong left, one
     crossing from the left asking weak right; ``tests/test_acasxu_logic.py``).
   * ``"worst"``: the advisory of the most threatening intruder alone. The most threatening one is
     the intruder whose network most strongly prefers an alert, i.e. with the largest margin
     ``score[COC] - min(score[alerts])``. (Not "the lowest best non-COC score": the score level
     rises as a conflict gets closer, so the lowest scores belong to the most distant intruder.)

   Intruders beyond the consideration range are ignored in both modes; with none left, the
   advisory is COC without evaluating any network.
4. The advisory is the argmin (lower is better, README "Outputs and advisory choice"). Its turn rate
   (0, +-1.5, +-3 deg/s, positive = left, README) is clipped to ``max_turn_rate``, the cap the paper
   applies to both logics (2 deg/s, paper §IV).
5. While the advisory is COC the aircraft steers back to its route: the first turn rate of the
   Dubins path to its next waypoint (``agent.prediction.intent_path``), within the turn-rate limit.
   That return to course is where livelock comes from (the paper's introduction, after Stroeve et
   al.); it is deliberately not suppressed.

No plan, no delay compensation: ``plan_u``/``plan_states`` are None and ``queue`` stays empty. The
response delay is applied by the world's delay line exactly as for the MPC under pi_common: the
advisory issued now acts after the delay.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from agent.acasxu.geometry import M_PER_FT, acas_inputs
from agent.acasxu.nnet import ADVISORIES, TAUS_S, TURN_RATES_DEG, NetworkBank, network_dir
from agent.prediction import intent_turn_rates
from agent.route import RouteTracker
from agent.types import Decision, OwnState, Pose, Track
from bus_schemas.logic_settings import AcasXuSettings
from bus_schemas.vocabulary import MAX_TURN_RATE_RAD, MULTI_THREAT_MODES  # MULTI_THREAT_MODES: module docstring, step 3

__all__ = [
    "COC",
    "MULTI_THREAT_MODES",
    "DEFAULT_MAX_TURN_RATE",
    "CONSIDERATION_RANGE_M",
    "AcasXuConfig",
    "AcasXuLogic",
    "advisory_turn_rate",
    "combine_scores",
]

COC = ADVISORIES.index("COC")  # README "Outputs and advisory choice": output 0 is clear of conflict
# Paper §IV: |u| <= 2 deg/s, applied to both logics (the advisories' 3 deg/s is clipped to it).
DEFAULT_MAX_TURN_RATE = MAX_TURN_RATE_RAD
# README ".nnet layout", line 6: the largest range input is 60760 ft (18.5 km). Beyond it the
# network sees the clipped range, i.e. an intruder nearer than it is, so farther intruders are
# not considered (ours, from that input box).
CONSIDERATION_RANGE_M = 60760.0 * M_PER_FT


@dataclass(frozen=True)
class AcasXuConfig:
    """Settings of the ACAS Xu logic.

    max_turn_rate: cap on the commanded turn rate (rad/s), paper §IV (2 deg/s for both logics).
    network_dir: folder with the 45 networks; None = ``network_dir()`` default
        ($DAA_ACASXU_DIR, else ../shared/acasxu next to the repository).
    tau_index: index into TAUS_S; network Y = tau_index + 1. 0 = co-altitude (README).
    multi_threat: how per-intruder scores combine, one of MULTI_THREAT_MODES (module docstring).
    """

    max_turn_rate: float = DEFAULT_MAX_TURN_RATE
    network_dir: str | None = None
    tau_index: int = 0
    multi_threat: str = "sum"

    def __post_init__(self):
        if not (math.isfinite(self.max_turn_rate) and self.max_turn_rate > 0.0):
            raise ValueError(f"max_turn_rate must be finite and > 0 rad/s, got {self.max_turn_rate}")
        if isinstance(self.tau_index, bool) or not isinstance(self.tau_index, int) \
                or not 0 <= self.tau_index < len(TAUS_S):
            raise ValueError(f"tau_index must be an int in 0..{len(TAUS_S) - 1}, got {self.tau_index!r}")
        if self.multi_threat not in MULTI_THREAT_MODES:
            raise ValueError(f"multi_threat must be one of {MULTI_THREAT_MODES}, got {self.multi_threat!r}")


def advisory_turn_rate(advisory: int, max_turn_rate: float) -> float:
    """The advisory's turn rate (rad/s, positive = left; README), clipped to +-max_turn_rate."""
    u = math.radians(TURN_RATES_DEG[advisory])
    return float(min(max(u, -max_turn_rate), max_turn_rate))


def combine_scores(scores: np.ndarray, mode: str) -> tuple[int, np.ndarray]:
    """Combine per-intruder scores (M, 5) into one advisory: (advisory index, combined (5,) scores).

    ``"sum"``: argmin of the column sums. ``"worst"``: the row with the largest margin
    ``score[COC] - min(score[alerts])``, and its argmin (module docstring, step 3).
    """
    s = np.asarray(scores, dtype=float)
    if s.ndim != 2 or s.shape[1] != len(ADVISORIES) or s.shape[0] == 0:
        raise ValueError(f"scores must have shape (M>=1, {len(ADVISORIES)}), got {s.shape}")
    if mode == "sum":
        combined = s.sum(axis=0)
    elif mode == "worst":
        alerts = np.delete(s, COC, axis=1)
        margin = s[:, COC] - alerts.min(axis=1)
        combined = s[int(np.argmax(margin))]
    else:
        raise ValueError(f"multi_threat must be one of {MULTI_THREAT_MODES}, got {mode!r}")
    return int(np.argmin(combined)), combined


class AcasXuLogic:
    """One aircraft's ACAS Xu stand-in: keeps its route, its previous advisory and the networks."""

    def __init__(self, ac_id: int, speed: float, route: list[Pose], config: AcasXuConfig | None = None):
        self.ac_id = ac_id
        self.speed = float(speed)
        self.cfg = config if config is not None else AcasXuConfig()
        self.route = RouteTracker(route)
        self.queue: list[float] = []  # no delay compensation: nothing is announced as queued
        # Resolve and check the folder now (FileNotFoundError naming it), not at the first conflict,
        # and load the five networks of this tau index (all that decide() can ask for).
        self.bank = NetworkBank(network_dir(self.cfg.network_dir))
        for adv in range(len(ADVISORIES)):
            self.bank.get(adv, self.cfg.tau_index)
        self.prev_advisory = COC  # README: network X = previous advisory + 1, starting at COC

    def decide(self, own: OwnState, tracks: list[Track]) -> Decision:
        t0 = time.perf_counter()
        umax = self.cfg.max_turn_rate
        waypoint = self.route.update(own)
        near = [tr for tr in tracks if math.hypot(tr.x - own.x, tr.y - own.y) < CONSIDERATION_RANGE_M]
        info: dict = {"threats": [tr.ac_id for tr in near]}
        if near:
            net = self.bank.get(self.prev_advisory, self.cfg.tau_index)
            x = np.stack([acas_inputs((own.x, own.y), own.sigma, own.speed, (tr.x, tr.y), (tr.vx, tr.vy))
                          for tr in near])
            scores = net.evaluate(x)
            advisory, combined = combine_scores(scores, self.cfg.multi_threat)
            info.update(network=net.name, scores=combined.tolist())
        else:
            advisory = COC
        if advisory == COC:
            u = intent_turn_rates(own.pose, waypoint, self.speed, umax, 1)  # intent_path's, without the states
            turn_rate = float(np.clip(u[0], -umax, umax))
        else:
            turn_rate = advisory_turn_rate(advisory, umax)
        self.prev_advisory = advisory
        name = ADVISORIES[advisory]
        info.update(advisory=name, status=f"acasxu:{name}", solve_time_s=time.perf_counter() - t0)
        return Decision(turn_rate=turn_rate, plan_u=None, plan_states=None, info=info)


def build(setup, settings: AcasXuSettings) -> AcasXuLogic:
    """The factory of the logic ``acasxu`` (bus_schemas.logics): ``setup`` is an agent.logic.LogicSetup;
    the network folder is ``settings.network_dir``, else DAA_ACASXU_DIR, else ../shared/acasxu."""
    config = AcasXuConfig(max_turn_rate=float(setup.max_turn_rate), network_dir=settings.network_dir,
                          tau_index=settings.tau_index, multi_threat=settings.multi_threat)
    return AcasXuLogic(setup.ac_id, setup.speed, list(setup.route), config)
