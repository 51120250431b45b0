"""Session set-up: the fast path's compiled loops (agent/sqp_kernels.py) are built into Numba's
cache once, before any test starts agent processes that would otherwise each compile them at
the same time (tens of seconds on two cores, inside a run's join or real-time deadlines)."""


def pytest_sessionstart(session):
    from agent.sqp import warm_up_kernels

    warm_up_kernels()
