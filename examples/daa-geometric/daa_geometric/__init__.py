"""A geometric closest-approach resolver: an example of a daa-mpc logic in a package of its own.

The spec is all that the registry loads (``bus_schemas.logics``): the world process reads the
settings model from it to check a scenario, and only the agent that flies the logic imports
``daa_geometric.logic`` through ``factory``.
"""
from __future__ import annotations

from pydantic import Field

from bus_schemas.logic_settings import LogicSettings
from bus_schemas.logics import LogicSpec
from bus_schemas.units import NM


class GeometricSettings(LogicSettings):
    """Its thresholds: the protected zone and the look-ahead (matched to the paper's rho and N)."""

    protected_radius_m: float = Field(1.8 * NM, gt=0.0)  # the paper's rho (§IV): 3333.6 m
    lookahead_s: float = Field(120.0, gt=0.0, le=600.0)  # the paper's N = 120 steps of 1 s
    heading_gain: float = Field(0.05, gt=0.0)  # rad/s of turn per rad of heading error, back on route


SPEC = LogicSpec(name="geometric", settings=GeometricSettings, factory="daa_geometric.logic:build",
                 policy="common", summary="geometric closest-approach resolver (example plug-in)")
