"""Session set-up: the fast path's compiled loops (agent/sqp_kernels.py) are built into Numba's
cache once, before any test starts agent processes that would otherwise each compile them at
the same time (tens of seconds on two cores, inside a run's join or real-time deadlines).
Fixtures shared by several test modules live here too."""
import pytest


def _acasxu_absent() -> str | None:
    """Why the ACAS Xu networks cannot be read here (the folder and where its name came from), or None."""
    from agent.acasxu.nnet import network_dir

    try:
        network_dir()
    except FileNotFoundError as err:
        return str(err).split(". ")[0]
    return None


def pytest_collection_modifyitems(config, items):
    """A clone without ``../shared`` (and no DAA_ACASXU_DIR) skips the tests that read the networks,
    naming the folder; CI has them, so nothing is skipped there."""
    marked = [item for item in items if item.get_closest_marker("needs_acasxu")]
    why = _acasxu_absent() if marked else None
    if why is not None:
        skip = pytest.mark.skip(reason=f"needs the ACAS Xu networks: {why}")
        for item in marked:
            item.add_marker(skip)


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
