"""Each built-in logic's settings: one typed, validated structure per logic, its defaults here.

A logic's settings are checked when a scenario file or a command line is read (``world.scenario``,
``daa``), travel in ``AgentConfig.settings`` and are checked again with the same model when the
agent builds its logic (``agent.logic``), so a value the logic would refuse is refused at load,
naming the field. A third-party logic declares its own model, a subclass of ``LogicSettings``
(``bus_schemas.logics``).

Units are SI unless the name says otherwise (``_deg``: degrees, ``_rho``: multiples of the MPC's
separation radius rho).

This module must not import from the ``agent`` or ``world`` packages (agent and world both read it).
"""
from __future__ import annotations

from typing import Any, Literal, Optional

from pydantic import BaseModel, ConfigDict, Field, model_validator

from bus_schemas.units import FT, NM
from bus_schemas.vocabulary import (MAX_HORIZON, MIN_HORIZON, PAPER_HORIZON, SIDED_HORIZON, Cost, DelayEstimate,
                                    MultiThreat, Reference, Resume, Solver, Variant)


class LogicSettings(BaseModel):
    """The base of every logic's settings: unknown names, NaN and infinities are refused."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)

    def as_wire(self) -> dict[str, float | int | str | bool]:
        """The settings as ``AgentConfig.settings``: the values set, defaults resolved, no None."""
        return self.model_dump(mode="json", exclude_none=True)


class NoSettings(LogicSettings):
    """A logic without settings (route following)."""


# -- the MPC (agent/mpc_logic.py) ------------------------------------------------------------------
# The sided variant's defaults (ours, tuned on the paper grid); the paper variant keeps eq. (2) as
# printed (agent/mpc.py MpcParams: R = 1000, isotropic Q, the disk constraint, no rate limit).
SIDED_R = 1e9  # weight on successive control differences
SIDED_CROSS_RATIO = 0.01  # cross-track share of Q on position
# Turn-rate change per second (deg/s per s): a full reversal from +2 to -2 deg/s takes 2 s. At
# 120 kt, 2 deg/s is a 12.4 deg bank, so this asks a roll rate of about 12 deg/s. 1 deg/s per s
# (daa-sitl's earlier rate loop slewed the DHC-6's bank at 5 deg/s, about 0.8) cost 4 % of HMD in an
# encounter detected late (CPA 150 s after the start, 3186 m against 3311 m: tests/test_encounters.py);
# 2 cost 1 %. Without a limit, two equipped aircraft answering each other's last plan fell into a
# period-2 cycle of full reversals (benchmarks/reversals.py).
SIDED_TURN_ACCEL_DEG = 2.0
PAPER_R = 1000.0  # R on successive control differences (paper §IV)
# Length of the side rows' entry funnel, in rho, before the band (ours; agent/passing_side.py),
# against an intruder that publishes no plan and against one that does. Measured on 2026-12-17
# (benchmarks/funnel.py, docs/results/funnel, docs/results/table-2026-12-17c): 5 against every
# intruder took the deterministic rows' mean AFD down 7-8 % (one aircraft equipped) and 1-4 % (both),
# but with sensor errors and both equipped it cost 8 % and more; 5 against an unequipped intruder
# only lowered 7 of the 8 partial rows' mean AFD (-1.6 to -8.2 %) but raised stoch/sens/partial
# (1631 against 1627 m, MVP heading-only's figure) and the spread (the 90 deg / 120 kt crossing lost
# up to 2.5 km in some noisy seeds). The cause (docs/results/funnel_partial): the kept side was
# judged infeasible by all its rows, and a longer funnel often cannot be met at the tick the side is
# chosen, so the side was switched at once. Judged by its band alone (band_slack), 3 against an
# unequipped intruder lowered the mean AFD of all 8 partial rows, by 3.1-5.8 %, with LDWC 0
# (docs/results/funnel_partial_band). 1 against an equipped one, as before.
FUNNEL_RHO = 3.0
FUNNEL_RHO_EQUIPPED = 1.0  # the same against an intruder that publishes its plan (ours)
# The autopilot's turn-rate response, as the MPC models it: a lag whose equivalent dead time (the
# heading it loses against an instant response, per unit of rate change) is added to the commands on
# their way, in whole steps (issue 29). On daa-sitl's ArduPlane GUIDED loop behind the MAVLink adapter
# it measured 0.4-0.5 s (DHC-6, 120 kt) and 0.6-0.8 s (J3Cub, 25 m/s) for 0 -> 1, 0 -> 2 and
# +2 -> -2 deg/s; the real ArduPlane's step reached 63 % 1.6 s after the segment began, of which up
# to 1 s is the wait for the next command and about 1 s the 2 s window's lag
# (../shared/docs/arduplane-guided.md): one step. The unicycle responds at once: none.
AUTOPILOT_RESPONSE_LAG_S = 1.0
UNICYCLE_RESPONSE_LAG_S = 0.0

# The sided variant's planner (issue 31, docs/mpc.md "Near-optimal avoidance"): it minimises the
# additional flight distance itself (cost "afd"), over a horizon that holds the whole conflict and the
# way back from the first tick of a paper encounter (closest approach 300 s ahead), against side rows
# shaped as the disk they stand for. Measured on the 48 deterministic runs (docs/results/near-optimal/):
# mean AFD 1.06-1.23x the full-information bound per row, against 1.56-2.10x with eq. (2)'s tracking
# cost, N = 120 and the band; N = 240 gave 1.20-1.44x (the conflict is seen 60 s later).
# Move blocking far out (agent/sqp.py SqpSettings.block_far): from the 60th free control on, blocks of
# 10 s. Measured on the same runs: the same row means within 0.03x of the bound as 4 s blocks
# throughout, median solve 2.4 against 3.2 ms.
SIDED_BLOCK_FAR = 60
SIDED_BLOCK_FAR_LEN = 10
_VARIANT_DEFAULTS: dict[str, dict[str, Any]] = {
    "sided": {"solver": "sqp", "r": SIDED_R, "cross_ratio": SIDED_CROSS_RATIO, "disk": False,
              "turn_accel_deg": SIDED_TURN_ACCEL_DEG, "reference": "route", "horizon": SIDED_HORIZON,
              "cost": "afd", "side_shape": "disk", "share_reference": "route", "sqp_block_far": SIDED_BLOCK_FAR,
              "sqp_block_far_len": SIDED_BLOCK_FAR_LEN, "delay_estimate": "observed", "coordination": True,
              "plan_conflicts": True},
    "paper": {"solver": "ipopt", "r": PAPER_R, "cross_ratio": 1.0, "disk": True, "turn_accel_deg": 0.0,
              "reference": "intent", "horizon": PAPER_HORIZON, "cost": "track", "side_shape": "band",
              "share_reference": "intent", "delay_estimate": "nominal", "coordination": False,
              "plan_conflicts": False},
}


class MpcSettings(LogicSettings):
    """The intent-aware MPC (paper eq. (2); agent/mpc_logic.py). A setting left out takes its
    variant's default (``_VARIANT_DEFAULTS``)."""

    variant: Variant = "sided"
    solver: Optional[Solver] = None  # sqp (the fast path) for sided, ipopt for paper
    # N, steps of 1 s: the paper's 120 (§IV) for the paper variant, SIDED_HORIZON for the sided one
    horizon: Optional[int] = Field(None, ge=MIN_HORIZON, le=MAX_HORIZON)
    r: Optional[float] = Field(None, ge=0.0)  # R on successive control differences
    cost: Optional[Cost] = None  # what the plan minimises (agent/mpc.py MpcParams.cost): afd (sided), track (paper)
    q: float = Field(500.0, ge=0.0)  # Q on the position error at each step of the horizon (paper §IV: 500)
    q_f: float = Field(500.0, gt=0.0)  # Q_f on the position error at the horizon's end (paper §IV: 500)
    cross_ratio: Optional[float] = Field(None, gt=0.0, le=1.0)  # cross-track share of Q on position
    disk: Optional[bool] = None  # eq. (2c)'s disk constraint (the sided variant's half-planes replace it)
    turn_accel_deg: Optional[float] = Field(None, ge=0.0)  # deg/s per s; 0: no limit
    reference: Optional[Reference] = None  # route: the flight plan in time; intent: Dubins from now
    funnel_rho: float = Field(FUNNEL_RHO, gt=0.0)
    funnel_rho_equipped: float = Field(FUNNEL_RHO_EQUIPPED, gt=0.0)
    # The side rows along the relative track (agent/passing_side.py side_rows): "band", the full
    # offset over the band with the entry funnel before it; "disk", what the disk asks there
    side_shape: Optional[Literal["band", "disk"]] = None  # disk (sided); the paper variant has no side rows
    # An equipped neighbour's share rows (half of rho each) against its plan projected on its route
    # line ("route") or against its intent path from its present pose ("intent", before issue 31)
    share_reference: Optional[Reference] = None
    # m the side rows ask beyond rho + 30 m: a margin for the sensed positions' errors (SENSOR_MARGIN_M)
    separation_margin_m: float = Field(0.0, ge=0.0, le=1000.0)
    # s: the autopilot's response lag the plan allows for (in whole steps); None: the aircraft's
    # dynamics' (AUTOPILOT_RESPONSE_LAG_S on an autopilot, UNICYCLE_RESPONSE_LAG_S on the unicycle)
    response_lag_s: Optional[float] = Field(None, ge=0.0, le=10.0)
    # The response delay planned with: "nominal", the one the aircraft is told (a lognormal's mean,
    # paper §III-B); "observed", the dead time its own flight shows (agent/dead_time.py), the nominal
    # one until a command shows it (sided); the paper variant keeps the nominal one
    delay_estimate: Optional[DelayEstimate] = None
    # Coordinated passing sides (agent/mpc_logic.py MpcLogic._coordinated): each aircraft publishes the
    # sides it chose (Intent.sides); one with no side takes the other's, and of two the other way round
    # the lower id's is the pair's. Against several threats a side no plan can keep is switched
    # (MpcLogic._switch_infeasible). On in the sided variant; the paper variant has no sides
    coordination: Optional[bool] = None
    # Conflicts found on the own plan against each neighbour's predicted plan too, not only on the own
    # route reference against its intent path (agent/passing_side.py PassingSideMemory.update): in dense
    # traffic aircraft that had left their routes flew into each other unseen. On in the sided variant
    plan_conflicts: Optional[bool] = None
    # The fast path's iteration and blocking (agent/sqp.py SqpSettings); None: its own defaults there.
    sqp_max_iter: Optional[int] = Field(None, ge=1)
    sqp_step_tol_deg: Optional[float] = Field(None, gt=0.0)
    sqp_block_fine: Optional[int] = Field(None, ge=1)
    sqp_block_len: Optional[int] = Field(None, ge=1)
    sqp_block_far: Optional[int] = Field(None, ge=0)
    sqp_block_far_len: Optional[int] = Field(None, ge=1)
    sqp_compiled: Optional[bool] = None

    @model_validator(mode="after")
    def _resolve(self):
        for name, value in _VARIANT_DEFAULTS[self.variant].items():
            if getattr(self, name) is None:
                object.__setattr__(self, name, value)  # frozen model: resolved once, at validation
        if self.solver == "sqp" and self.variant != "sided":
            raise ValueError(f"solver 'sqp' solves the sided variant (half-plane rows); variant {self.variant!r} "
                             "(the disk of eq. (2c)) needs solver 'ipopt'")
        if self.solver == "sqp" and self.disk:
            raise ValueError("solver 'sqp' has no disk constraint (eq. (2c)); use solver 'ipopt' with disk = true")
        return self


# Settings added after results were recorded, with the value that flies as the code did before the
# setting existed: a run recorded without one flew that value (daa report names its column by the
# preset of today's code it matches). Issue 31 added the MPC's cost, q, q_f, side_shape, separation_margin_m,
# share_reference and delay_estimate; issue 32 coordination and plan_conflicts.
SETTINGS_BEFORE_THEY_EXISTED: dict[str, dict[str, Any]] = {
    "mpc": {"cost": "track", "q": 500.0, "q_f": 500.0, "side_shape": "band", "separation_margin_m": 0.0,
            "share_reference": "intent", "delay_estimate": "nominal", "coordination": False,
            "plan_conflicts": False},
}


# A separation margin for sensor errors (ours; issue 31 item 4; docs/mpc.md "A margin for sensor
# errors"): the sensed position of another aircraft errs by an AR(1) process of stationary SD 37.8 m
# per axis, correlated over minutes (coefficient 0.997 a second; paper §II-C after Stroeve et al.
# 2020). Near the closest approach the error along the side's normal is that SD (an equipped
# intruder's plan is placed at its sensed position; an unequipped one is predicted from its sensed
# velocity, SD 4.08 m/s, but only over the last few seconds there), so 3 SD, 113 m, keeps the true
# separation at rho but in 0.13 % of the closest approaches (one-sided normal).
SENSOR_MARGIN_M = 3.0 * 37.8


# -- ACAS Xu (agent/acasxu/logic.py) -----------------------------------------------------------------
class AcasXuSettings(LogicSettings):
    """The ACAS Xu research networks as a horizontal logic (agent/acasxu/logic.py)."""

    # The folder of the 45 .nnet files; None: DAA_ACASXU_DIR, else ../shared/acasxu (agent.acasxu.nnet).
    network_dir: Optional[str] = Field(None, min_length=1, max_length=256)
    # Network Y index - 1 (the network README, "File indices X and Y"): 0 = co-altitude, the paper's.
    tau_index: int = Field(0, ge=0, le=8)
    multi_threat: MultiThreat = "sum"  # several intruders: summed scores, or the worst one alone
    # ACAS X style coordination of equipped pairs: the aircraft that alerted first (at the same tick:
    # the lower id) keeps its sense, the other takes the complementary one (agent/acasxu/logic.py).
    # Off by default: uncoordinated and with the direct return, the logic is closer to the paper's ACAS
    # Xu row by row (11 of the 16 rows, docs/results/table-baselines/closest_to_acasxu_caveat.md);
    # the preset acasxu-coordinated turns both on.
    coordination: bool = False
    # After clear of conflict: "direct" turns back to the route at once (the paper's, and the source of
    # its livelock); "clear" holds the track until the networks, flown along the way back, stay clear.
    resume: Resume = "direct"


# -- BlueSky's MVP resolver (agent/mvp.py) --------------------------------------------------------------
class MvpSettings(LogicSettings):
    """The Modified Voltage Potential resolver as BlueSky implements it (``traffic/asas/mvp.py`` and
    ``resolution.py``), heading only: named after BlueSky's commands, defaults matched to the paper's
    rho and a 120 s look-ahead (the figures of domain-notes, "A peer to beat")."""

    zoner_m: float = Field(1.8 * NM, gt=0.0)  # ZONER: the protected zone's radius; the paper's rho (§IV)
    dtlook_s: float = Field(120.0, gt=0.0, le=600.0)  # DTLOOK: the conflict look-ahead (paper §IV's N)
    resofach: float = Field(1.01, ge=1.0, le=2.0)  # RFACH: the resolution's margin on ZONER (asas_mar, BlueSky)


# -- DAIDALUS-style direction bands (agent/bands.py) ---------------------------------------------------
class BandsSettings(LogicSettings):
    """Horizontal direction bands against the DO-365 well-clear volume, as NASA DAIDALUS computes
    them, with its resolution, recovery and persistence rules (agent/bands.py). Named after the keys
    of DAIDALUS's ``Configurations/DO_365B_no_SUM.conf``; its values unless said otherwise."""

    # The corrective alert (DO_365B's DWC_Phase_I alert 2): it is raised when the route ahead loses
    # well clear within alerting_time (55 s), and the bands are computed over early_alerting_time
    # (75 s), so that a resolution clears the alert with room to spare. (The file's lookahead_time,
    # 180 s, bounds every alert level.)
    alerting_time_s: float = Field(55.0, gt=0.0, le=600.0)
    early_alerting_time_s: float = Field(75.0, gt=0.0, le=600.0)
    # WCV_TAUMOD DTHR: DO_365B writes 0.66 nmi (1222.3 m); DO-365 Phase I's DMOD = HMD* is 4000 ft
    # (1219.2 m), the volume the world scores (bus_schemas.well_clear): that one, so the logic flies
    # the volume it is judged by.
    dthr_m: float = Field(4000.0 * FT, gt=0.0, le=20000.0)
    tthr_s: float = Field(35.0, ge=0.0, le=120.0)  # WCV_TAUMOD TTHR (DO-365 TAUMOD)
    step_hdir_deg: float = Field(1.0, gt=0.0, le=10.0)  # step_hdir: the bands' resolution
    # turn_rate: DAIDALUS's kinematic turn (DO_365B: 3 deg/s); None = the aircraft's own limit (ours is
    # 2 deg/s, paper §IV), since a band must be flyable by the aircraft that flies it.
    turn_rate_deg_s: Optional[float] = Field(None, gt=0.0, le=10.0)
    # Recovery bands, when no direction stays well clear: directions that keep this distance over the
    # look-ahead (min_horizontal_recovery = 0.66 nmi), shrunk by ca_factor (0.1) a step down to the
    # NMAC radius (horizontal_nmac = 500 ft) until some direction does.
    min_horizontal_recovery_m: float = Field(0.66 * NM, gt=0.0, le=20000.0)
    ca_factor: float = Field(0.1, gt=0.0, lt=1.0)
    horizontal_nmac_m: float = Field(500.0 * FT, gt=0.0, le=2000.0)
    # Persistence and hysteresis (DO_365B: hysteresis_time 5 s, persistence_time 4 s,
    # persistence_preferred_hdir 15 deg): a side of the conflict, once taken, is kept for at least
    # persistence_time and then left only for a resolution better by more than persistence_preferred_hdir;
    # the route is resumed only after it has been conflict-free for hysteresis_time.
    hysteresis_time_s: float = Field(5.0, ge=0.0, le=60.0)
    persistence_time_s: float = Field(4.0, ge=0.0, le=60.0)
    persistence_preferred_hdir_deg: float = Field(15.0, ge=0.0, le=180.0)

    @model_validator(mode="after")
    def _times(self):
        if self.early_alerting_time_s < self.alerting_time_s:
            raise ValueError(f"early_alerting_time_s ({self.early_alerting_time_s}) must be at least "
                             f"alerting_time_s ({self.alerting_time_s}), as in DAIDALUS")
        return self
