"""SIGTERM as Ctrl-C for `daa` (light: installed before any command's imports, so that a refused
option never waits for Dask): ``raise_terminated`` stops by a KeyboardInterrupt and notes it."""
from __future__ import annotations

import threading

TERMINATED = threading.Event()  # set by raise_terminated: the exit code says SIGTERM, not SIGINT


def raise_terminated(signum, frame) -> None:
    """A SIGTERM handler (``daa.cli.main`` installs it): stop as on Ctrl-C, by the same
    KeyboardInterrupt, and note it was SIGTERM."""
    TERMINATED.set()
    raise KeyboardInterrupt()
