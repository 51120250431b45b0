"""Sweeps of independent runs on Dask, written to ``runs.jsonl`` as each run finishes.

``run_sweep(specs, path, fn, workers=2, scheduler=None)`` runs ``fn(spec)`` for every spec whose
``key`` is not in ``path`` yet, on an embedded ``LocalCluster`` (``workers`` processes, one thread
each) or on the user's cluster at ``scheduler`` (``tcp://host:8786``; its workers need this package
installed, and the ACAS Xu networks for that logic). Results come back to this process and are
appended one JSON object per line, in the order they finish (``as_completed``); each line is written
in one ``write`` with SIGINT and SIGTERM held off, then flushed to disk (``fsync``). So:

- an interrupted sweep (Ctrl-C, a kill, a crash) keeps every finished run, and a rerun skips the
  keys already in the file and does only the rest;
- a last line cut by a hard kill is dropped when the file is next opened (its run is redone);
- Ctrl-C, or SIGTERM (``kill``, ``docker stop``, a batch scheduler's limit: ``daa`` turns it into the same
  KeyboardInterrupt, since a sweep started in the background inherits SIGINT ignored),
  cancels the pending futures and closes the client and the cluster before it returns;
- a run that raises is not written (a rerun retries it); the sweep finishes the others, then raises
  ``SweepError`` naming the failed keys.

A lock file (``runs.jsonl.lock``) refuses a second sweep writing to the same file at the same time.
"""
from __future__ import annotations

import contextlib
import json
import logging
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Callable, Iterable

RUNS_FILE = "runs.jsonl"


class SweepError(RuntimeError):
    """Some runs of a sweep failed (they are not in runs.jsonl; a rerun retries them)."""


# -- runs.jsonl ------------------------------------------------------------------------------------
def _parse(line: bytes) -> dict | None:
    try:
        rec = json.loads(line)
    except (json.JSONDecodeError, UnicodeDecodeError):
        return None
    return rec if isinstance(rec, dict) and isinstance(rec.get("key"), str) else None


def load_done(path: Path) -> dict[str, dict]:
    """The finished runs in ``path`` by key (the first record of a key wins; bad lines are skipped)."""
    done: dict[str, dict] = {}
    path = Path(path)
    if not path.exists():
        return done
    for line in path.read_bytes().split(b"\n"):
        if line.strip():
            rec = _parse(line)
            if rec is not None:
                done.setdefault(rec["key"], rec)
    return done


def repair_tail(path: Path) -> int:
    """Make ``path`` end on a complete line before appending to it; return the bytes dropped.

    A last line without its newline is what a hard kill leaves mid-write: if it is a complete
    record, its newline is added (the run is kept); otherwise it is cut off (the run is redone).
    """
    path = Path(path)
    if not path.exists() or path.stat().st_size == 0:
        return 0
    data = path.read_bytes()
    if data.endswith(b"\n"):
        return 0
    cut = data.rfind(b"\n") + 1
    with path.open("r+b") as f:
        if _parse(data[cut:]) is not None:
            f.seek(0, os.SEEK_END)
            f.write(b"\n")
            dropped = 0
        else:
            f.truncate(cut)
            dropped = len(data) - cut
        f.flush()
        os.fsync(f.fileno())
    return dropped




@contextlib.contextmanager
def _sigint_held():
    """Defer SIGINT (Ctrl-C) and SIGTERM until the block is done, so a line is never half written by us."""
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "pthread_sigmask"):
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


class RunsFile:
    """Append-only writer of runs.jsonl: one record per line, each on disk when ``append`` returns."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock_path = Path(str(self.path) + ".lock")
        for _ in range(10):
            self._lock = open(self._lock_path, "a")
            try:
                import fcntl

                fcntl.flock(self._lock.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except ImportError:  # not POSIX: no lock
                break
            except OSError:
                self._lock.close()
                raise SweepError(f"another sweep is writing to {self.path}; wait for it or use another folder") from None
            try:  # the lock file a closing writer removed is not the lock any more: take the new one
                if os.stat(self._lock_path).st_ino == os.fstat(self._lock.fileno()).st_ino:
                    break
            except FileNotFoundError:
                pass
            self._lock.close()
        else:
            raise SweepError(f"could not take the lock {self._lock_path}")
        repair_tail(self.path)
        self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)

    def append(self, rec: dict) -> None:
        data = (json.dumps(rec, separators=(",", ":")) + "\n").encode()
        with _sigint_held():
            view = memoryview(data)
            while view:
                n = os.write(self._fd, view)
                view = view[n:]
            os.fsync(self._fd)

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
        if not self._lock.closed:
            try:  # removed while still held, so no empty lock file is left behind
                os.unlink(self._lock_path)
            except FileNotFoundError:
                pass
            self._lock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# -- progress --------------------------------------------------------------------------------------
class _Progress:
    """A progress bar on stderr (rich) on a terminal; otherwise a plain line now and then."""

    def __init__(self, total: int, done: int, description: str, enabled: bool):
        self.total, self.done, self.failed = total, done, 0
        self.enabled = enabled
        self._t0 = time.perf_counter()
        self._last_line = -1e9
        self._bar = None
        if not enabled:
            return
        if sys.stderr.isatty():
            from rich.console import Console
            from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn,
                                       TimeRemainingColumn)

            self._bar = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                                 TextColumn("runs{task.fields[failed]}"), TimeElapsedColumn(), TextColumn("eta"),
                                 TimeRemainingColumn(), console=Console(stderr=True), transient=False)
            self._task = self._bar.add_task(description, total=total, completed=done, failed="")
            self._bar.start()
        else:
            self._description = description
            self._line(force=True)

    def _line(self, force: bool = False) -> None:
        now = time.perf_counter()
        if force or now - self._last_line >= 10.0 or self.done == self.total:
            failed = f", {self.failed} failed" if self.failed else ""
            print(f"{self._description}: {self.done}/{self.total} runs{failed} ({now - self._t0:.0f} s)",
                  file=sys.stderr, flush=True)
            self._last_line = now

    def advance(self, ok: bool) -> None:
        if ok:
            self.done += 1
        else:
            self.failed += 1
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.update(self._task, completed=self.done,
                             failed=f", {self.failed} failed" if self.failed else "")
        else:
            self._line()

    def close(self) -> None:
        if self._bar is not None:
            self._bar.stop()
            self._bar = None


# -- the cluster -----------------------------------------------------------------------------------
def open_client(workers: int = 2, scheduler: str | None = None):
    """(client, cluster): a Client on the user's scheduler (cluster None), or on a new LocalCluster."""
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError as err:
        raise SweepError(f"sweeps need dask.distributed ({err}); pip install 'dask[distributed]'") from None

    if scheduler:
        try:
            return Client(scheduler, timeout="30s"), None
        except (OSError, TimeoutError, ValueError) as err:
            raise SweepError(f"cannot connect to the Dask scheduler {scheduler!r}: {err}") from None
    # The worker processes ignore SIGINT from their start (daa/sweep_worker.py, preloaded): a Ctrl-C at
    # the terminal reaches the whole process group, and only this process acts on it, by cancelling
    # the futures and closing the cluster, which stops the workers. A Ctrl-C while the cluster
    # starts interrupts the start (KeyboardInterrupt), like one at any other time.
    # dashboard_address ":0": the scheduler's HTTP server takes a free port (None would still try 8787,
    # which another sweep on the machine may hold).
    try:
        cluster = LocalCluster(n_workers=max(1, int(workers)), threads_per_worker=1, processes=True,
                               dashboard_address=":0", silence_logs=logging.CRITICAL, preload=[WORKER_PRELOAD])
    except KeyboardInterrupt:
        _drop_half_started_clusters()
        raise
    try:
        client = Client(cluster)
        client.register_plugin(_QuietWorker(), name="daa-quiet-worker")
        return client, cluster
    except BaseException:
        cluster.close()
        raise


try:
    from distributed.diagnostics.plugin import WorkerPlugin as _WorkerPlugin
except ImportError:  # dask not installed: the sweep says so when it starts
    _WorkerPlugin = object


WORKER_PRELOAD = "daa.sweep_worker"  # each LocalCluster worker ignores SIGINT (see that module)


def _drop_half_started_clusters() -> None:
    """After a Ctrl-C in the middle of LocalCluster's start: close what was started, and keep
    dask's exit hook from tripping over the half-made cluster (an AssertionError traceback)."""
    for name in ("asyncio", "distributed", "tornado"):  # the workers' aborted start, reported as errors
        logging.getLogger(name).setLevel(logging.CRITICAL)
    try:
        from distributed.deploy.spec import SpecCluster
    except ImportError:
        return
    instances = getattr(SpecCluster, "_instances", None)
    for c in list(instances or ()):
        with contextlib.suppress(BaseException):
            c.close(timeout=5)
    with contextlib.suppress(Exception):
        instances.clear()
    _stop_spawning_children()


def _stop_spawning_children(quiet_for: float = 0.3, limit: float = 5.0) -> None:
    """Stop every child process, until none has appeared for ``quiet_for`` seconds.

    A worker process still being spawned would die reading its start-up data from us (the
    semaphores it names are gone once we exit), with a traceback on the terminal. SIGTERM ends it
    silently. The cluster's start-up thread may spawn one more after a first sweep (CI saw it), and
    ``multiprocessing.active_children`` misses a process whose start has not returned yet, so this
    asks the kernel (psutil, a dependency of dask.distributed) and repeats until it stays quiet.
    """
    import multiprocessing
    from multiprocessing import resource_tracker

    import psutil

    tracker = getattr(resource_tracker._resource_tracker, "_pid", None)  # ours: it unlinks the semaphores
    me = psutil.Process()
    deadline = time.monotonic() + limit
    last_seen = time.monotonic()
    try:
        while time.monotonic() < deadline:
            try:
                kids = [k for k in me.children(recursive=True) if k.pid != tracker]
            except psutil.Error:
                return
            if kids:
                last_seen = time.monotonic()
                for k in kids:
                    with contextlib.suppress(psutil.Error):
                        k.terminate()
                psutil.wait_procs(kids, timeout=2)
            elif time.monotonic() - last_seen >= quiet_for:
                return
            else:
                time.sleep(0.02)
    finally:
        multiprocessing.active_children()  # reaps what was stopped (no zombies left behind)


class _QuietWorker(_WorkerPlugin):
    """Our LocalCluster's workers log only errors that matter (not each connection closing)."""

    def setup(self, worker):
        logging.getLogger("distributed").setLevel(logging.CRITICAL)


def close_client(client, cluster, graceful: bool = True) -> None:
    """Close what ``open_client`` opened (``graceful``: retire the workers first)."""
    # Dask logs connection closings at INFO once the cluster has given its logging level back: quiet
    log = logging.getLogger("distributed")
    level = log.level
    log.setLevel(logging.CRITICAL)
    try:
        if graceful and cluster is not None:  # workers first: no heartbeat errors from a closing scheduler
            with contextlib.suppress(Exception):
                client.retire_workers(close_workers=True)
        with contextlib.suppress(Exception):
            client.close(timeout=10)
        if cluster is not None:
            with contextlib.suppress(Exception):
                cluster.close(timeout=20)
    finally:
        log.setLevel(level)


# -- the sweep -------------------------------------------------------------------------------------
def run_sweep(specs: Iterable, path: Path, fn: Callable, *, workers: int = 2, scheduler: str | None = None,
              progress: bool | Callable[[int, int], None] | None = True, description: str = "sweep",
              client=None) -> dict[str, dict]:
    """Run ``fn(spec)`` (a picklable function returning a dict with ``"key": spec.key``) for every
    spec not yet in ``path``; return ``{key: record}`` for all specs, in the order of ``specs``.

    ``progress``: True for a bar on stderr, a callable ``(done, total)`` called after each run, or
    None/False for silence. ``client``: an existing dask Client to use (then nothing is started or
    closed here; ``workers`` and ``scheduler`` are ignored).
    """
    specs = list(specs)
    path = Path(path)
    by_key = {}
    for s in specs:
        by_key.setdefault(s.key, s)
    with RunsFile(path) as out:
        done = load_done(path)
        todo = [s for k, s in by_key.items() if k not in done]
        total = len(by_key)
        bar = _Progress(total, total - len(todo), description, enabled=progress is True)
        if callable(progress):
            progress(total - len(todo), total)
        failures: dict[str, str] = {}
        if todo:
            own = client is None
            if own:
                try:
                    client, cluster = open_client(workers, scheduler)
                except KeyboardInterrupt:
                    bar.close()
                    print(f"interrupted while the workers started: {len(done)} of {total} runs are in {path}; "
                          "run the same command again to resume", file=sys.stderr, flush=True)
                    raise
            futures = []
            graceful = False
            try:
                from dask.distributed import as_completed

                futures = client.map(fn, todo, pure=False)
                spec_of = {f.key: s for f, s in zip(futures, todo)}
                for fut in as_completed(futures):
                    s = spec_of[fut.key]
                    if fut.status == "finished":
                        rec = fut.result()
                        if rec.get("key") != s.key:
                            raise SweepError(f"run function returned key {rec.get('key')!r} for {s.key!r}")
                        out.append(rec)
                        done[s.key] = rec
                        bar.advance(True)
                    else:
                        exc = fut.exception() if fut.status == "error" else None
                        failures[s.key] = f"{type(exc).__name__}: {exc}" if exc is not None else fut.status
                        bar.advance(False)
                    if callable(progress):
                        progress(len(done), total)
                    fut.release()
                graceful = True
            except BaseException as err:
                with contextlib.suppress(Exception):
                    client.cancel([f for f in futures if not f.done()], force=True)
                if isinstance(err, KeyboardInterrupt):
                    bar.close()
                    # counted in the file: the interrupt, held off during a write, is raised as the
                    # write ends, before ``done`` has the run just written
                    with contextlib.suppress(Exception):
                        done = load_done(path)
                    print(f"interrupted: {len(done)} of {total} runs are in {path}; run the same command again "
                          "to resume", file=sys.stderr, flush=True)
                raise
            finally:
                bar.close()
                if own:
                    close_client(client, cluster, graceful)
        else:
            bar.close()
    if failures:
        first = next(iter(failures.items()))
        raise SweepError(f"{len(failures)} of {total} runs failed (not written; a rerun retries them). "
                         f"First: {first[0]}: {first[1]}")
    return {k: done[k] for k in by_key}

