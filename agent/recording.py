"""An agent's part of a run's Rerun recording: its plan, its neighbours' predictions, its commands.

Layout (entity paths, timeline, application id): ``bus_schemas/rerun_layout.py``. At every decision
(time t on ``sim_time``) the agent logs

* its plan (``Decision.plan_states``, the MPC's state sequence from t) as a line strip;
* the neighbours' paths it predicted (``Decision.info["predictions"]``, id -> (N+1, 2)), one strip
  each, labelled;
* the command it sent (deg/s, positive = left);
* its status / ACAS Xu advisory, as a text log line when it changes.

A logic without a plan (route follower, ACAS Xu) logs no plan; a plan or prediction that stops
being produced is replaced by an empty one, so the map never shows a stale one.

Per-step data is buffered and sent in columns (``send_columns``) every ``flush_every`` decisions
and at ``close()`` (one Rerun call per entity per batch, not per step); every decision is kept.

Use (an agent process, e.g. ``daa-agent --id N``)::

    rec = AgentRecorder(run_id, ac_id, path=f"{run_id}-ac{ac_id}.rrd")  # or stream=<shared stream>
    ...
    cmd, intent = core.step(state, observations)      # each tick
    rec.log_decision(state.t, core.last_decision)
    ...
    rec.close()

This module does not import ``world``: the agent records only what it knows.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr

from agent.types import Decision
from bus_schemas import rerun_layout as L


def open_stream(run_id: str, path: str | Path) -> rr.RecordingStream:
    """A recording stream of this run (recording id = run id) saving to ``path``; no wall clock."""
    stream = rr.RecordingStream(L.APPLICATION_ID, recording_id=run_id)
    stream.set_log_time_enabled(False)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    stream.save(path)
    return stream


class AgentRecorder:
    """Logs one agent's decisions into a Rerun recording (see the module docstring)."""

    def __init__(self, run_id: str, ac_id: int, path: str | Path | None = None, *,
                 stream: rr.RecordingStream | None = None, flush_every: int = 30):
        if (path is None) == (stream is None):
            raise ValueError("AgentRecorder: give exactly one of path or stream")
        self.run_id, self.ac_id = run_id, int(ac_id)
        self.stream = stream if stream is not None else open_stream(run_id, path)
        self._owns_stream = stream is None
        self.flush_every = max(1, int(flush_every))
        self._had_plan = self._had_preds = False
        self._last_status: str | None = None
        self._reset_buffers()
        self.stream.log(L.command_sent(ac_id), rr.SeriesLines(names=f"AC{ac_id} sent by agent (deg/s)",
                                                              colors=[L.colour(ac_id)], widths=1.0), static=True)

    def _reset_buffers(self) -> None:
        self._t: list[float] = []
        self._sent: list[float] = []  # rad/s
        self._plan_t: list[float] = []
        self._plans: list[np.ndarray | None] = []  # None: an empty row (no plan any more)
        self._pred_t: list[float] = []
        self._preds: list[list[tuple[int, np.ndarray]]] = []  # per row: (neighbour id, (N+1, 2))

    def log_decision(self, t: float, decision: Decision | None) -> None:
        """Record the decision taken at time t (s). ``None`` (no decision this tick) records nothing."""
        if decision is None:
            return
        t = float(t)
        self._t.append(t)
        self._sent.append(float(decision.turn_rate))
        if decision.plan_states is not None:
            self._plan_t.append(t)
            self._plans.append(np.array(decision.plan_states, dtype=float)[:, :2])  # a copy: plans may be reused
            self._had_plan = True
        elif self._had_plan:
            self._plan_t.append(t)
            self._plans.append(None)
            self._had_plan = False
        preds = decision.info.get("predictions") or {}
        if preds or self._had_preds:
            self._pred_t.append(t)
            self._preds.append([(j, np.array(preds[j], dtype=float)[:, :2]) for j in sorted(preds)])
            self._had_preds = bool(preds)
        status = str(decision.info.get("advisory") or decision.info.get("status") or "")
        if status != self._last_status:  # rare: logged at once
            self.stream.set_time(L.TIMELINE, duration=t)
            self.stream.log(L.agent_log(self.ac_id), rr.TextLog(f"AC{self.ac_id}: {status}",
                                                                level=rr.TextLogLevel.INFO))
            self._last_status = status
        if len(self._t) >= self.flush_every:
            self.flush()

    def flush(self) -> None:
        """Send the buffered decisions to the recording, in columns."""
        s, i = self.stream, self.ac_id
        if self._t:
            s.send_columns(L.command_sent(i), indexes=[rr.TimeColumn(L.TIMELINE, duration=np.asarray(self._t))],
                           columns=rr.Scalars.columns(scalars=np.degrees(self._sent)))
        if self._plan_t:
            strips = [p for p in self._plans if p is not None]
            lengths = [0 if p is None else 1 for p in self._plans]
            n = len(strips)
            s.send_columns(L.plan(i), indexes=[rr.TimeColumn(L.TIMELINE, duration=np.asarray(self._plan_t))],
                           columns=rr.LineStrips2D.columns(strips=strips, colors=[L.colour(i, 200)] * n,
                                                           radii=[-1.0] * n, labels=[f"AC{i} plan"] * n
                                                           ).partition(lengths))
        if self._pred_t:
            flat = [(j, xy) for row in self._preds for j, xy in row]
            s.send_columns(L.predictions(i), indexes=[rr.TimeColumn(L.TIMELINE, duration=np.asarray(self._pred_t))],
                           columns=rr.LineStrips2D.columns(
                               strips=[xy for _, xy in flat], colors=[L.colour(j, 140) for j, _ in flat],
                               radii=[-1.0] * len(flat), labels=[f"AC{j} as predicted by AC{i}" for j, _ in flat],
                           ).partition([len(row) for row in self._preds]))
        self._reset_buffers()

    def close(self) -> None:
        """Send what is buffered; if this recorder opened the file, finalize it."""
        self.flush()
        self.stream.flush()
        if self._owns_stream:
            self.stream.disconnect()
