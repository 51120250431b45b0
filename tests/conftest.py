"""Session set-up: the fast path's compiled loops (agent/sqp_kernels.py) are built into Numba's
cache once, before any test starts agent processes that would otherwise each compile them at
the same time (tens of seconds on two cores, inside a run's join or real-time deadlines).
Fixtures shared by several test modules live here too."""
import pytest


def pytest_sessionstart(session):
    from agent.sqp import warm_up_kernels

    warm_up_kernels()


@pytest.fixture
def pair():
    """A Zenoh router and one client connected to it, on a free localhost port."""
    from bus_schemas.zenoh_bus import ZenohBus
    from tests.dist_util import free_port

    port = free_port()
    router = ZenohBus(mode="router", listen=[f"tcp/127.0.0.1:{port}"])
    client = ZenohBus(mode="client", connect=[f"tcp/127.0.0.1:{port}"], open_timeout_s=10)
    yield router, client
    client.close()
    router.close()
