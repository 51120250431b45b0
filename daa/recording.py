"""Recording runs in Rerun, at the composition root: in-process recording, merging, reviewing.

In-process (``daa run --record RUN.rrd``): the world's recorder (``world/recording.py``) and one
agent recorder per aircraft (``agent/recording.py``) share ONE recording stream that saves to ONE
file. They are driven by ``daa.runner.run_inprocess``'s ``on_step`` hook, which runs each tick after
the agents decided and before the world advances.

Distributed (``daa-world`` / ``daa-agent --id N`` over Zenoh): each process writes its own file with
the same application id and recording id (= the run id), e.g. ``RUN-world.rrd``, ``RUN-ac1.rrd``,
``RUN-ac2.rrd``. Nothing is sent between processes for recording, so recording adds no traffic
and no coupling, and a process that dies still leaves its own file. Rerun treats data with the
same recording id as one recording: ``rerun RUN-*.rrd`` (or ``daa review RUN-*.rrd``) shows
them as one, and ``daa merge-recordings RUN.rrd RUN-*.rrd`` (Rerun's ``rerun rrd merge``) writes
the single file to keep.
"""
from __future__ import annotations

import os
import re
import subprocess
import sys
import uuid
from pathlib import Path

from agent.recording import AgentRecorder
from daa.runner import run_inprocess
from world.engine import RunResult, World
from world.recording import WorldRecorder, open_stream
from world.scenario import Scenario


def new_run_id(scenario: Scenario) -> str:
    """A fresh run id (also the recording id): ``<scenario>-s<seed>-<8 hex>``, bus-key safe."""
    name = re.sub(r"[^A-Za-z0-9_-]", "_", scenario.name)[:40]
    return f"{name}-s{scenario.seed}-{uuid.uuid4().hex[:8]}"


class InProcessRecorder:
    """The world's and every agent's recorder on one stream saving to one file.

    Pass ``on_step`` to ``run_inprocess`` and call ``finish()`` after it returns (it logs the last
    sample, which no tick sees, and finalizes the file).
    """

    def __init__(self, path: str | Path, run_id: str):
        self.path, self.run_id = Path(path), run_id
        self.stream = open_stream(run_id, self.path)
        self.world_rec = WorldRecorder(run_id, stream=self.stream)
        self.agent_recs: dict[int, AgentRecorder] = {}
        self._world: World | None = None
        self._last: dict[int, int] = {}  # id of the last decision logged per aircraft

    def on_step(self, world: World, decisions: dict) -> None:
        if self._world is None:
            self._world = world
            self.world_rec.start(world)  # statics + sample k = 0
        else:
            self.world_rec.log_tick(world)  # sample k, commands of step k-1
        for i, d in decisions.items():
            if d is None or self._last.get(i) == id(d):  # a failed decision leaves the previous one
                continue
            self._last[i] = id(d)
            rec = self.agent_recs.get(i)
            if rec is None:
                rec = self.agent_recs[i] = AgentRecorder(self.run_id, i, stream=self.stream)
            rec.log_decision(world.t, d)

    def finish(self) -> None:
        if self._world is not None:
            self.world_rec.log_tick(self._world)  # the last sample, k = T
        self.world_rec.close()
        for rec in self.agent_recs.values():
            rec.close()
        self.stream.flush()
        self.stream.disconnect()  # finalizes the file (footer)


def record_run(scenario: Scenario, path: str | Path, run_id: str | None = None, on_step=None) -> RunResult:
    """Run ``scenario`` in process and record it to ``path`` (one .rrd); ``on_step`` as for
    ``run_inprocess``, after the recorder's."""
    run_id = run_id or new_run_id(scenario)
    rec = InProcessRecorder(path, run_id)

    def step(world, decisions):
        rec.on_step(world, decisions)
        if on_step is not None:
            on_step(world, decisions)

    try:
        return run_inprocess(scenario, run_id, on_step=step)
    finally:
        rec.finish()


# -- Rerun's own CLI ---------------------------------------------------------------------------------
def rerun_cli() -> list[str]:
    """The command that runs the ``rerun`` CLI shipped with rerun-sdk (honours RERUN_CLI_PATH)."""
    return [sys.executable, "-m", "rerun_cli"]


def merge_recordings(out: str | Path, inputs: list[str | Path]) -> subprocess.CompletedProcess:
    """Merge .rrd files (e.g. the world's and each agent's, same recording id) into ``out``."""
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    return subprocess.run([*rerun_cli(), "rrd", "merge", "-o", str(out), *map(str, inputs)],
                          capture_output=True, text=True)


def has_screen(env=None, platform: str | None = None) -> bool:
    """Whether a native viewer window can open: always on macOS/Windows; on Linux and other Unix
    only with an X11 (DISPLAY) or Wayland (WAYLAND_DISPLAY) display."""
    env = os.environ if env is None else env
    platform = sys.platform if platform is None else platform
    if platform.startswith(("darwin", "win")):
        return True
    return bool(env.get("DISPLAY") or env.get("WAYLAND_DISPLAY"))


def headless_hint(paths: list[Path]) -> str:
    files = " ".join(str(p) for p in paths)
    return (f"no screen here (neither DISPLAY nor WAYLAND_DISPLAY is set), so the Rerun viewer cannot open.\n"
            f"  Copy {files} to a machine with a screen and run `daa review {files}` (or `rerun {files}`),\n"
            f"  or serve it to a browser from here: `rerun --web-viewer {files}`.")


def open_viewer(paths: list[Path]) -> int:
    """Open the native Rerun viewer on the files (blocks until it is closed); its exit code."""
    return subprocess.call([*rerun_cli(), *map(str, paths)])
