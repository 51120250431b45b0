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
5. Coordination (``coordination``; off by default, on in the preset ``acasxu-coordinated``): an equipped pair takes complementary senses, as
   ACAS X coordination does. Each aircraft publishes the sense it flies (``Intent.sense``: +1 left,
   -1 right) and when it took it. An aircraft whose neighbour took a sense first (at the same tick:
   the neighbour with the lower id) keeps to the complementary sense: its advisory is the best-scored
   one of that sense whenever its network alerts (COC stays COC). Complementary means that both
   turns move the predicted miss vector to the same side (:func:`complementary_sense`): in a
   head-on both turn left or both right, never one each. A neighbour that publishes no intent (not
   equipped, or lost) leaves the aircraft uncoordinated.
6. While the advisory is COC the aircraft steers back to its route: the first turn rate of the
   Dubins path to its next waypoint (``agent.prediction.intent_path``), within the turn-rate limit.
   Turning back at once (``resume = "direct"``) is where the livelock of the paper's introduction
   comes from (after Stroeve et al.): with the research networks the same-speed 45 and 90 deg
   crossings flew 16-29 km of extra distance that way. ``resume = "clear"`` (``acasxu-coordinated``) turns back
   only when the way back is clear: the COC network, evaluated every ``RESUME_STEP_S`` along the
   Dubins path back for ``RESUME_LOOKAHEAD_S`` with the intruders flying straight, advises COC
   throughout; until then the aircraft holds its track. (Holding until the intruders diverge, as
   BlueSky's resume-to-route does, did not help: a pair flying side by side is not closing, and the
   turn back alerted again.)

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
from agent.prediction import intent_path, intent_turn_rates
from agent.route import RouteTracker
from agent.types import Decision, OwnState, Pose, Track
from bus_schemas.logic_settings import AcasXuSettings
from bus_schemas.vocabulary import MAX_TURN_RATE_RAD, MULTI_THREAT_MODES, RESUME_RULES  # module docstring, steps 3, 6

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
    """Settings of the ACAS Xu logic (coordination and resume: module docstring, steps 5 and 6).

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
    coordination: bool = False
    resume: str = "direct"

    def __post_init__(self):
        if not (math.isfinite(self.max_turn_rate) and self.max_turn_rate > 0.0):
            raise ValueError(f"max_turn_rate must be finite and > 0 rad/s, got {self.max_turn_rate}")
        if isinstance(self.tau_index, bool) or not isinstance(self.tau_index, int) \
                or not 0 <= self.tau_index < len(TAUS_S):
            raise ValueError(f"tau_index must be an int in 0..{len(TAUS_S) - 1}, got {self.tau_index!r}")
        if self.multi_threat not in MULTI_THREAT_MODES:
            raise ValueError(f"multi_threat must be one of {MULTI_THREAT_MODES}, got {self.multi_threat!r}")
        if self.resume not in RESUME_RULES:
            raise ValueError(f"resume must be one of {RESUME_RULES}, got {self.resume!r}")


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


# The way back is checked this far ahead, at this step (ours: two minutes, the paper's horizon N,
# paper §IV; every 5 s keeps it to 24 network evaluations per intruder and tick).
RESUME_LOOKAHEAD_S = 120
RESUME_STEP_S = 5
MISS_DIRECTION_MIN_M = 1.0  # m: a predicted miss shorter than this has no direction; the normal of vrel is used


def advisory_sense(advisory: int) -> int:
    """+1 for a left turn advisory, -1 for a right one, 0 for COC (README's turn rates' signs)."""
    return int(np.sign(TURN_RATES_DEG[advisory]))


def complementary_sense(own_xy, own_v, peer_xy, peer_v, peer_sense: int) -> int:
    """The own sense that moves the predicted miss vector the same way as the peer's turn; 0 if the
    own turn cannot move it (then the own aircraft is free to choose).

    With m the peer's position relative to the own at the closest approach and n its direction, a
    turn of sense s changes the peer's velocity by s w perp(v_peer) and the own's by s w perp(v_own);
    m moves along n by ``s_peer perp(v_peer).n`` and by ``-s_own perp(v_own).n``: the two agree for
    ``s_own = -s_peer sign(perp(v_peer).n) sign(perp(v_own).n)``, which is the same whichever way n
    points, so both aircraft reach it from the same data (n is taken from the relative motion when m
    is too short to have a direction: an exact head-on).
    """
    r = np.asarray(peer_xy, float) - np.asarray(own_xy, float)
    vo, vp = np.asarray(own_v, float), np.asarray(peer_v, float)
    vrel = vp - vo
    vv = float(vrel @ vrel)
    tcpa = max(0.0, -float(r @ vrel) / vv) if vv > 1e-9 else 0.0
    m = r + vrel * tcpa
    if float(np.hypot(*m)) >= MISS_DIRECTION_MIN_M:
        n = m
    elif vv > 1e-9:
        n = np.array([-vrel[1], vrel[0]])
    else:
        n = np.array([-r[1], r[0]])
    a = float(np.array([-vp[1], vp[0]]) @ n)  # perp(v_peer) . n
    b = float(np.array([-vo[1], vo[0]]) @ n)  # perp(v_own) . n
    if abs(b) < 1e-9 or abs(a) < 1e-9 or peer_sense == 0:
        return 0
    return int(-peer_sense * np.sign(a) * np.sign(b))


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
        self.reads_intents = self.cfg.coordination  # the neighbours' senses (agent.logic.Logic)
        self.sense, self.sense_since = 0, 0.0  # published (Intent.sense): module docstring, step 5
        self.holding = False  # clear of conflict, the way back not yet clear (step 6)

    def _required_sense(self, own: OwnState, near: list[Track]) -> tuple[int, int | None]:
        """The sense a neighbour that took one first leaves this aircraft (0: free), and its id."""
        v = (own.speed * math.cos(own.sigma), own.speed * math.sin(own.sigma))
        for tr in sorted(near, key=lambda tr: math.hypot(tr.x - own.x, tr.y - own.y)):
            if tr.sense == 0:
                continue
            first = self.sense == 0 or tr.sense_since < self.sense_since or \
                (tr.sense_since == self.sense_since and tr.ac_id < self.ac_id)
            if first:
                return complementary_sense((own.x, own.y), v, (tr.x, tr.y), (tr.vx, tr.vy), tr.sense), tr.ac_id
        return 0, None

    def _way_back_clear(self, own: OwnState, waypoint, near: list[Track]) -> bool:
        """Does the COC network advise COC all along the Dubins path back (step 6)?"""
        states, _ = intent_path(own.pose, waypoint, self.speed, self.cfg.max_turn_rate, RESUME_LOOKAHEAD_S)
        ks = np.arange(RESUME_STEP_S, RESUME_LOOKAHEAD_S + 1, RESUME_STEP_S)
        x = np.stack([acas_inputs((states[k, 0], states[k, 1]), states[k, 2], self.speed,
                                  (tr.x + tr.vx * k, tr.y + tr.vy * k), (tr.vx, tr.vy))
                      for k in ks for tr in near])
        scores = self.bank.get(COC, self.cfg.tau_index).evaluate(x).reshape(len(ks), len(near), -1)
        return all(combine_scores(sc, self.cfg.multi_threat)[0] == COC for sc in scores)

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
            if self.cfg.coordination and advisory != COC:
                required, peer = self._required_sense(own, near)
                if required and advisory_sense(advisory) != required:
                    advisory = min((a for a in range(len(ADVISORIES)) if advisory_sense(a) == required),
                                   key=lambda a: combined[a])
                    info.update(coordinated_with=peer)
        else:
            advisory = COC
        if advisory != COC:
            sense = advisory_sense(advisory)
            if sense != self.sense:
                self.sense, self.sense_since = sense, own.t
            self.holding = self.cfg.resume == "clear"
            turn_rate = advisory_turn_rate(advisory, umax)
        else:
            self.sense, self.sense_since = 0, 0.0
            if self.holding and near and not self._way_back_clear(own, waypoint, near):
                turn_rate = 0.0  # hold the track: turning back now would alert again
            else:
                self.holding = False
                u = intent_turn_rates(own.pose, waypoint, self.speed, umax, 1)  # intent_path's, without the states
                turn_rate = float(np.clip(u[0], -umax, umax))
        self.prev_advisory = advisory
        name = ADVISORIES[advisory] if advisory != COC or not self.holding else "COC-hold"
        info.update(advisory=name, status=f"acasxu:{name}", solve_time_s=time.perf_counter() - t0)
        return Decision(turn_rate=turn_rate, plan_u=None, plan_states=None, info=info)


def build(setup, settings: AcasXuSettings) -> AcasXuLogic:
    """The factory of the logic ``acasxu`` (bus_schemas.logics): ``setup`` is an agent.logic.LogicSetup;
    the network folder is ``settings.network_dir``, else DAA_ACASXU_DIR, else ../shared/acasxu."""
    config = AcasXuConfig(max_turn_rate=float(setup.max_turn_rate), network_dir=settings.network_dir,
                          tau_index=settings.tau_index, multi_threat=settings.multi_threat,
                          coordination=settings.coordination, resume=settings.resume)
    return AcasXuLogic(setup.ac_id, setup.speed, list(setup.route), config)
