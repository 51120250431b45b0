"""Helpers of the distributed-run tests: start `daa-world` / `daa-agent` processes, compare results.

Processes are started as ``python -m world.main`` / ``python -m agent.main`` (the console scripts'
modules) with an optional command prefix (``ip netns exec NS``), their output goes to log files
under the test's tmp_path, and every process a helper started is killed by its pid when the test
ends. The in-process reference run is computed in a subprocess from the same scenario options
(``python -m tests.dist_util REF_OUT -- <daa-world scenario options>``), so it can run while the
distributed run does.
"""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

PY = sys.executable
ROOT = Path(__file__).resolve().parents[1]
METRIC_KEYS = ("ldwc", "nmac", "hmd_m", "afd_m", "first_ldwc_t", "hmd_by_pair", "afd_by_aircraft", "pairs",
               "delays_s", "seed")


def free_port(udp: bool = False) -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM if udp else socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env() -> dict:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


class Procs:
    """The processes of one test; ``close()`` kills whatever is still running, by pid."""

    def __init__(self, logdir: Path):
        self.logdir = logdir
        self.procs: list[subprocess.Popen] = []

    def start(self, name: str, args: list[str], prefix: list[str] = ()) -> subprocess.Popen:
        log = open(self.logdir / f"{name}.log", "w")
        p = subprocess.Popen([*prefix, *args], stdout=log, stderr=subprocess.STDOUT, cwd=ROOT, env=_env(),
                             start_new_session=True)
        p.name, p.logfile = name, self.logdir / f"{name}.log"
        log.close()
        self.procs.append(p)
        return p

    def world(self, port: int, out: Path, scenario_args: list[str], *, run: str, host: str = "127.0.0.1",
              extra: list[str] = (), prefix: list[str] = (), name: str = "world") -> subprocess.Popen:
        return self.start(name, [PY, "-m", "world.main", "--listen", f"tcp/{host}:{port}", "--run", run,
                                 "--out", str(out), *scenario_args, *extra], prefix)

    def agent(self, ac: int, port: int, *, run: str, host: str = "127.0.0.1", prefix: list[str] = (),
              name: str | None = None, extra: list[str] = ()) -> subprocess.Popen:
        return self.start(name or f"agent{ac}", [PY, "-m", "agent.main", "--id", str(ac), "--connect",
                                                 f"tcp/{host}:{port}", "--run", run, *extra], prefix)

    def reference(self, out: Path, scenario_args: list[str]) -> subprocess.Popen:
        return self.start("reference", [PY, "-m", "tests.dist_util", str(out), "--", *scenario_args])

    def logs(self) -> str:
        return "\n".join(f"--- {p.name} (rc={p.poll()}) ---\n{p.logfile.read_text()[-3000:]}" for p in self.procs)

    def wait(self, p: subprocess.Popen, timeout: float) -> int:
        try:
            return p.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"{p.name} did not finish in {timeout:.0f} s\n{self.logs()}") from None

    def close(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                try:
                    os.kill(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    pass


def wait_for_line(path: Path, text: str, timeout: float, proc: subprocess.Popen | None = None) -> None:
    """Wait until ``text`` appears in the log file (fails early if ``proc`` exits)."""
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if path.exists() and text in path.read_text():
            return
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"{proc.name} exited (rc={proc.returncode}) before {text!r}:\n{path.read_text()}")
        time.sleep(0.1)
    raise AssertionError(f"{text!r} not in {path} after {timeout:.0f} s:\n{path.read_text() if path.exists() else ''}")


def until(pred, timeout: float = 10.0) -> bool:
    """Poll ``pred`` until it holds or ``timeout`` s pass; its last value."""
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if pred():
            return True
        time.sleep(0.01)
    return pred()


def metrics_of(summary: dict) -> dict:
    return {k: summary[k] for k in METRIC_KEYS}


def reference_main(argv: list[str]) -> None:
    """``python -m tests.dist_util OUT -- <scenario options>``: the in-process run's metrics + digest."""
    out, rest = argv[0], argv[argv.index("--") + 1:]
    from daa.runner import run_inprocess
    from world.main import build_scenario, parse_args
    from world.session import trajectory_digest

    sc = build_scenario(parse_args(rest))
    res = run_inprocess(sc)
    s = res.summary()
    s["trajectory_sha256"] = trajectory_digest(res)
    Path(out).write_text(json.dumps(s))


if __name__ == "__main__":
    reference_main(sys.argv[1:])
