"""The composition root: wires agents and the world together for in-process runs.

This is the only module that imports both ``agent`` and ``world``. Messages still go through the
bus and the codec, exactly as they would over Zenoh, so an in-process run and a distributed
lock-step run see the same bytes.
"""
from __future__ import annotations

from typing import Callable

from threadpoolctl import threadpool_limits

from agent.node import AgentNode
from bus_schemas.bus import InMemoryBus
from daa.errors import RunFailed
from world.engine import RunResult, World
from world.node import WorldNode
from world.scenario import Scenario


# The MPC's matrices are small (about 240 x 120): a second BLAS thread gains nothing on them and,
# with one process per core (sweep workers, agents), only contends for the cores.
BLAS_THREADS = 1


def run_inprocess(scenario: Scenario, run_id: str = "local",
                  on_step: Callable[[World, dict], None] | None = None, external: dict | None = None) -> RunResult:
    """Run one scenario to its end in this process (lock-step, deterministic). Raises RunFailed if
    an aircraft's logic cannot be built (never flies it on as unequipped). ``external``: the
    simulators of its ``sitl`` aircraft, given by the caller (``daa.fly``: a real autopilot);
    None: daa-sitl ones, built here."""
    with threadpool_limits(limits=BLAS_THREADS, user_api="blas"):
        return _run(scenario, run_id, on_step, external)


def _run(scenario: Scenario, run_id: str, on_step, given=None) -> RunResult:
    if given is not None:
        return _run_world(scenario, run_id, on_step, given)
    external = {}
    if any(a.dynamics == "sitl" for a in scenario.aircraft):
        from daa.sitl import external_dynamics  # JSBSim and MAVLink only when a scenario asks for them

        external = external_dynamics(scenario)
    try:
        return _run_world(scenario, run_id, on_step, external)
    finally:
        for sim in external.values():
            sim.close()


def _run_world(scenario: Scenario, run_id: str, on_step, external) -> RunResult:
    bus = InMemoryBus()
    world = World(scenario, run_id, external)
    wnode = WorldNode(bus, world)
    agents = {i: AgentNode(bus, run_id, i) for i in sorted(world.ac)}
    wnode.send_configs()
    try:
        failed = [a.failure or f"aircraft {i}: no logic (its config was not taken)"
                  for i, a in agents.items() if a.core is None]
        if failed:
            raise RunFailed("; ".join(failed))
        while not world.done:
            wnode.tick()
            if on_step is not None:
                on_step(world, {i: a.core.last_decision for i, a in agents.items() if a.core})
            wnode.advance()
    finally:
        for a in agents.values():
            a.close()
        wnode.close()
        bus.close()
    return world.result()
