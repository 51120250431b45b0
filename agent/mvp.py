"""BlueSky's Modified Voltage Potential resolver (Hoekstra et al.), heading only, as a logic.

What BlueSky does (``bluesky/traffic/asas/detection.py`` StateBased, ``mvp.py``, ``resolution.py``),
written again for one aircraft of this project, once a second, on its own tracks (noisy positions
and velocities, straight-line predictions):

1. Detection: an intruder is in conflict when its straight-line closest approach is inside the
   protected zone (``ZONER``) and the time it enters it is within the look-ahead (``DTLOOK``) and
   its exit still ahead.
2. Resolution: per conflict, the velocity change that moves the own aircraft away from the
   intruder's position at the closest approach, ``dv = -(R / erratum - dcpa) / tcpa * dcpa_unit``,
   with ``R = ZONER * RFACH`` and BlueSky's ``erratum`` (so that the new track grazes the zone instead
   of cutting it), or ``(R - dcpa) / tcpa`` inside it; a head-on (``dcpa`` under 10 m) takes the
   perpendicular. Each aircraft resolves the whole conflict (BlueSky without priority rules), and
   the changes of all conflicts add up.
3. Heading only (``RMETHH HDG``): the new track is that of ``v + dv``, the speed is kept (our
   aircraft fly at constant speed, paper §II-A). The turn toward it is at most 2 deg/s.
4. Resume to route (``resumenav``): a pair stays in resolution until it is past its closest
   approach, out of the zone, and not a "bouncing" conflict; meanwhile, with no conflict detected
   any more, the aircraft holds its track; then it flies direct to its next waypoint (BlueSky's
   ``direct``: the bearing to it, not a path that rejoins the planned track; with the Dubins return
   the other logics fly, the 45 deg / 120 kt crossing flew back into conflict, 17.4 km of AFD).

Where it differs from BlueSky, and why: BlueSky's autopilot turns at the bank angle and its
resolution acts at once; here the turn rate is the command, clipped to the aircraft's limit, and it
acts after the run's response delay (policy ``common``: MVP has no delay compensation). Detection
uses the tracks this aircraft is given, with their sensor errors, not the true states.
"""
from __future__ import annotations

import math
import time

import numpy as np

from agent.logic import LogicSetup
from agent.route import RouteTracker
from agent.types import Decision, OwnState, Track
from bus_schemas.logic_settings import MvpSettings

HEAD_ON_DCPA_M = 10.0  # m: below this the closest approach has no direction; take the perpendicular (BlueSky)
BOUNCING_TRACK_DEG = 30.0  # deg: tracks this close, inside R: a bouncing conflict, stays in resolution (BlueSky)


def conflict(own_xy, own_v, tr: Track, zoner: float, dtlook: float):
    """BlueSky's state-based detection of one pair: (tcpa, drel, vrel) if in conflict, else None.
    ``drel``, ``vrel``: the intruder's position and velocity relative to the own aircraft."""
    drel = np.array([tr.x - own_xy[0], tr.y - own_xy[1]])
    vrel = np.array([tr.vx - own_v[0], tr.vy - own_v[1]])
    dv2 = float(vrel @ vrel)
    if dv2 < 1e-9:  # no relative motion: the distance stays as it is
        return (0.0, drel, vrel) if float(drel @ drel) < zoner ** 2 else None
    tcpa = -float(drel @ vrel) / dv2
    dcpa2 = max(0.0, float(drel @ drel) - tcpa * tcpa * dv2)
    if dcpa2 >= zoner ** 2:
        return None
    half = math.sqrt((zoner ** 2 - dcpa2) / dv2)
    return (tcpa, drel, vrel) if tcpa - half <= dtlook and tcpa + half > 0.0 else None


def resolution_dv(drel: np.ndarray, vrel: np.ndarray, tcpa: float, rpz: float) -> np.ndarray:
    """BlueSky's MVP velocity change of the pair (horizontal): the own aircraft flies ``v - dv``."""
    dist = float(np.hypot(*drel))
    dcpa = drel + vrel * tcpa
    dabs = float(np.hypot(*dcpa))
    intrusion = rpz - dabs
    if dabs <= HEAD_ON_DCPA_M:
        dabs = HEAD_ON_DCPA_M
        dcpa = np.array([drel[1] / dist * dabs, -drel[0] / dist * dabs])
    t = max(abs(tcpa), 1e-3)
    if rpz < dist and dabs < dist:
        erratum = math.cos(math.asin(rpz / dist) - math.asin(dabs / dist))
        return (rpz / erratum - dabs) * dcpa / (t * dabs)
    return intrusion * dcpa / (t * dabs)


class MvpLogic:
    """One aircraft's MVP: its pairs in resolution and its route."""

    reads_intents = False  # straight-line predictions from the tracks alone (agent.logic.Logic)
    publishes_plan = False

    def __init__(self, setup: LogicSetup, settings: MvpSettings):
        self.s, self.speed, self.umax = settings, setup.speed, setup.max_turn_rate
        self.route = RouteTracker(list(setup.route))
        self.resolving: set[int] = set()  # BlueSky's resopairs: intruders in resolution, before their CPA

    def decide(self, own: OwnState, tracks: list[Track]) -> Decision:
        t0 = time.perf_counter()
        s = self.s
        waypoint = self.route.update(own)
        xy = (own.x, own.y)
        v = np.array([own.speed * math.cos(own.sigma), own.speed * math.sin(own.sigma)])
        rpz = s.zoner_m * s.resofach
        dv = np.zeros(2)
        conflicts = []
        for tr in tracks:
            c = conflict(xy, v, tr, s.zoner_m, s.dtlook_s)
            if c is not None:
                conflicts.append(tr.ac_id)
                dv -= resolution_dv(c[1], c[2], c[0], rpz)
        self.resolving |= set(conflicts)
        for tr in tracks:  # resumenav: a pair leaves resolution past its CPA, out of the zone, not bouncing
            if tr.ac_id in self.resolving and tr.ac_id not in conflicts:
                drel = np.array([tr.x - own.x, tr.y - own.y])
                vrel = np.array([tr.vx, tr.vy]) - v
                dist = float(np.hypot(*drel))
                bouncing = abs(math.degrees(math.remainder(own.sigma - tr.sigma, 2 * math.pi))) < BOUNCING_TRACK_DEG \
                    and dist < rpz
                if float(drel @ vrel) > 0.0 and dist >= s.zoner_m and not bouncing:
                    self.resolving.discard(tr.ac_id)
        self.resolving &= {tr.ac_id for tr in tracks}  # an intruder no longer reported is no pair
        if conflicts:
            target = math.atan2(v[1] + dv[1], v[0] + dv[0])  # heading only: the track of v + dv
            u = math.remainder(target - own.sigma, 2 * math.pi)  # within one step if it can
            status = "mvp:resolve"
        elif self.resolving:
            u, status = 0.0, "mvp:hold"  # resolved, before the CPA: hold the track
        elif waypoint is not None:  # BlueSky's recovery: direct to the next waypoint
            u = math.remainder(math.atan2(waypoint.y - own.y, waypoint.x - own.x) - own.sigma, 2 * math.pi)
            status = "mvp:route"
        else:
            u, status = 0.0, "mvp:route"
        return Decision(turn_rate=float(min(max(u, -self.umax), self.umax)),
                        info={"status": status, "threats": conflicts, "solve_time_s": time.perf_counter() - t0})


def build(setup: LogicSetup, settings: MvpSettings) -> MvpLogic:
    """The factory of the logic ``mvp`` (bus_schemas.logics)."""
    return MvpLogic(setup, settings)
