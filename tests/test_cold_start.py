"""A cold start (issue 27): three MPC agents whose fast path compiles from nothing (an empty Numba
cache) take longer to build their logics than the world's join timeout. They report that they are
building, and the world waits for them (up to world.session.BUILD_TIMEOUT_S) instead of giving up
at its timeout while they go on (the finding: exit 3 for the world, 0 for the agents)."""
from __future__ import annotations

import json

from bus_schemas import exit_codes
from tests.dist_util import Procs, free_port
import pytest

pytestmark = pytest.mark.slow  # the quick tier (-m "not slow") leaves these out: docs/contributing.md


def test_three_cold_mpc_agents_are_waited_for(tmp_path, monkeypatch):
    from world.grid import circle_encounter
    from world.scenario import dump_toml

    scenario = tmp_path / "circle3.toml"
    scenario.write_text(dump_toml(circle_encounter(3, 12_000.0, 120.0, duration=60.0, name="circle3")))
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "cold-numba-cache"))  # nothing compiled yet
    procs = Procs(tmp_path)
    try:
        port, out = free_port(), tmp_path / "dist.json"
        w = procs.world(port, out, ["--scenario", str(scenario)], run="cold", extra=["--join-timeout", "3"])
        agents = [procs.agent(i, port, run="cold") for i in (1, 2, 3)]
        assert procs.wait(w, 600) == exit_codes.OK, procs.logs()
        for a in agents:
            assert procs.wait(a, 60) == exit_codes.OK, procs.logs()
        log = w.logfile.read_text()
        assert "agents ready; running" in log
        d = json.loads(out.read_text())["distributed"]
        assert d["status"] == "completed" and d["steps"] == 60
        assert d["ready_after_s"] > 3.0, d["ready_after_s"]  # past its 3 s timeout: it waited for the builds
    finally:
        procs.close()
