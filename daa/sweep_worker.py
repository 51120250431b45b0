"""Preloaded into each worker process of a sweep's LocalCluster (``daa.sweep.open_client``).

A Ctrl-C at the terminal reaches the whole process group; only the sweep's own process should act
on it (it cancels the runs and closes the cluster, which stops the workers). So each worker ignores
SIGINT from its start.
"""
import signal
import threading


def dask_setup(worker) -> None:
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    else:  # signal handlers can only be set from the main thread: say so, the sweep still works
        worker_log = __import__("logging").getLogger("daa.sweep")
        worker_log.warning("sweep worker: not on the main thread; Ctrl-C may reach it")
