"""The world's part of a run's Rerun recording: truth, commands, separation, status, settings.

Layout (entity paths, timeline, application id): ``bus_schemas/rerun_layout.py``. The world logs

* static: the settings document (scenario as in ``RunResult.scenario``, seed, drawn delays, run id),
  each aircraft's planned route, series names and colours, and the viewer blueprint;
* on ``sim_time`` at every sample t = k·dt (k = 0..T): each aircraft's true position and trail;
  per pair the horizontal separation (m), loss of DAA well clear and NMAC (0/1), computed with the
  pure functions of ``world.metrics`` on the true states at t; and, at t = (k-1)·dt, the command
  issued and the command in effect over that step (deg/s), so the response delay is visible.

In traffic (aircraft that enter and leave: ``enter_s``, ``[airspace]``) an aircraft is recorded
over its own flight only, the samples ``RunResult.flights`` gives it, as it is scored: nothing
before it enters, and its position and trail are cleared at the sample after its last, so the map
shows only the aircraft in the run; a pair's series cover the samples both fly.

Per-step data is buffered and sent in columns (``send_columns``) every ``flush_every`` samples
and at ``close()``: one Rerun call per entity per batch instead of one per entity per step, which
keeps the overhead of recording a few per cent of the run (benchmarks/bench_recording.py). Every
sample is kept; only the file lags the run by at most ``flush_every`` samples (what a crash of the
process would lose).

Use (a world process, e.g. ``daa-world``)::

    rec = WorldRecorder(run_id, path="run-world.rrd")   # or stream=<a shared rr.RecordingStream>
    rec.start(world)                 # once, before the first step: statics + sample k = 0
    while not world.done:
        ...                          # tick, collect the commands
        world.step(commands)
        rec.log_tick(world)          # after every step: sample k, commands of step k-1
    rec.close()

Recording is a side effect at the edge: nothing in ``world.engine`` depends on it.
"""
from __future__ import annotations

import json
from itertools import combinations
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from bus_schemas import rerun_layout as L
from world import metrics
from world.engine import World, planned_trajectory
from world.scenario import to_toml_dict


def open_stream(run_id: str, path: str | Path | None = None) -> rr.RecordingStream:
    """A recording stream of this run (recording id = run id), saving to ``path`` if given.

    Only the ``sim_time`` timeline is kept (the wall-clock ``log_time`` is switched off), so the
    recording is a function of the run.
    """
    stream = rr.RecordingStream(L.APPLICATION_ID, recording_id=run_id)
    stream.set_log_time_enabled(False)
    stream.set_log_tick_enabled(False)
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        stream.save(path)
    return stream


def settings_markdown(world: World, run_id: str) -> str:
    """The run's settings: RunResult.scenario + seed + delays, as a markdown document with JSON."""
    sc = world.scenario
    delays = {str(i): a.delay_s for i, a in sorted(world.ac.items())}
    steps = {str(i): a.delay_steps for i, a in sorted(world.ac.items())}
    settings = {"run_id": run_id, "scenario": to_toml_dict(sc), "seed": sc.seed, "delays_s": delays,
                "delay_steps": steps}
    lines = [
        f"# {sc.name}", "",
        "| setting | value |", "|---|---|",
        f"| run id | `{run_id}` |",
        f"| scenario | `{sc.name}` |",
        f"| seed | {sc.seed} |",
        f"| logic / policy | {sc.logic} / {sc.policy} |",
        f"| logic settings | {', '.join(f'{k} = {v}' for k, v in sc.logic_settings.items()) or 'none'} |",
        f"| delay setting | {sc.delay} |",
        f"| drawn delays (s) | {', '.join(f'AC{i}: {d:g}' for i, d in delays.items())} |",
        f"| sensor errors | {sc.sensor_errors} |",
        f"| duration, dt (s) | {sc.duration_s:g}, {sc.dt_s:g} |",
        "",
        "Units: metres, seconds; map in the local ENU frame (x east, y north; the map view is drawn "
        "north-up). Turn rates in deg/s, positive = left turn. Status series: 1 = loss of DAA well "
        "clear (DO-365) / NMAC, 0 = none.",
        "", "## Settings (JSON)", "", "```json", json.dumps(settings, indent=1), "```", "",
    ]
    return "\n".join(lines)


def blueprint(ac_ids: list[int]) -> rrb.Blueprint:
    """Map (2D, north-up) | time series (separation, status, commands) | settings."""
    return rrb.Blueprint(
        rrb.Horizontal(
            # origin "/" so that the y mirror logged on /map (north up) applies in this view
            rrb.Spatial2DView(name="Map (ENU, m, north up)", origin="/", contents=f"/{L.MAP}/**"),
            rrb.Vertical(
                rrb.TimeSeriesView(name="Horizontal separation (m)", origin=f"/{L.SEPARATION}"),
                rrb.TimeSeriesView(name="Loss of well clear / NMAC (0/1)", origin=f"/{L.STATUS}"),
                rrb.TimeSeriesView(name="Turn-rate commands (deg/s)", origin=f"/{L.COMMANDS}"),
            ),
            rrb.Vertical(
                rrb.TextDocumentView(name="Settings", origin=f"/{L.SETTINGS}"),
                rrb.TextLogView(name="Agents", origin=f"/{L.AGENTS}"),
                row_shares=[3, 1],
            ),
            column_shares=[3, 2, 1],
        ),
        rrb.TimePanel(timeline=L.TIMELINE),
    )


class WorldRecorder:
    """Logs the world's side of a run into a Rerun recording (see the module docstring)."""

    def __init__(self, run_id: str, path: str | Path | None = None, *,
                 stream: rr.RecordingStream | None = None, send_blueprint: bool = True, flush_every: int = 30):
        if (path is None) == (stream is None):
            raise ValueError("WorldRecorder: give exactly one of path or stream")
        self.run_id = run_id
        self.stream = stream if stream is not None else open_stream(run_id, path)
        self._owns_stream = stream is None
        self._send_blueprint = send_blueprint
        self.flush_every = max(1, int(flush_every))
        self._ids: list[int] = []
        self._speed: dict[int, float] = {}
        self._trails: dict[int, list[tuple[float, float]]] = {}  # the whole true track so far
        self._last_k: int | None = None
        self._recorded_prev: set[int] = set()  # the aircraft recorded at the sample before
        self._dt = 1.0  # s, the world's (start)
        self._reset_buffers()

    def _reset_buffers(self) -> None:
        # per aircraft, over the samples it is recorded at (its flight): the sample index k, the
        # state, and its trail's length then; the steps it was flown, with their commands
        self._k: dict[int, list[int]] = {i: [] for i in self._ids}
        self._state: dict[int, list[tuple[float, float, float, float]]] = {i: [] for i in self._ids}
        self._tlen: dict[int, list[int]] = {i: [] for i in self._ids}
        self._cmd_k: dict[int, list[int]] = {i: [] for i in self._ids}
        self._issued: dict[int, list[float]] = {i: [] for i in self._ids}
        self._in_effect: dict[int, list[float]] = {i: [] for i in self._ids}
        self._cleared: list[tuple[int, int]] = []  # (k, aircraft): its flight ended at the sample before
        self._samples = 0

    # -- once ---------------------------------------------------------------------------------
    def start(self, world: World) -> None:
        """Static data (settings, planned routes, series styles, blueprint), then sample k = 0."""
        s = self.stream
        self._ids = ids = sorted(world.ac)
        self._speed = {i: world.ac[i].speed for i in ids}
        self._dt = world.dt
        self._reset_buffers()
        s.log(L.SETTINGS, rr.TextDocument(settings_markdown(world, self.run_id),
                                          media_type=rr.MediaType.MARKDOWN), static=True)
        # North-up map: the 2D view draws +y downwards, so the map is mirrored once in y here.
        # Logged positions stay the true ENU metres.
        s.log(L.MAP, rr.Transform3D(scale=[1.0, -1.0, 1.0]), static=True)
        for spec in world.scenario.aircraft:
            route = [(w.x_m, w.y_m, w.sigma) for w in spec.route]
            pl = planned_trajectory(spec.x_m, spec.y_m, spec.speed, route, world.n_steps, world.dt)
            s.log(L.planned_route(spec.id), rr.LineStrips2D([pl], colors=[(150, 150, 150)], radii=[-1.0],
                                                            labels=[f"AC{spec.id} planned"]), static=True)
        for i in ids:
            c = L.colour(i)
            s.log(L.command_issued(i), rr.SeriesLines(names=f"AC{i} issued (deg/s)", colors=[c], widths=1.0),
                  static=True)
            s.log(L.command_in_effect(i), rr.SeriesLines(names=f"AC{i} in effect (deg/s)", colors=[c], widths=2.5),
                  static=True)
        for i, j in combinations(ids, 2):
            p = metrics.pair_key(i, j)
            s.log(L.separation(p), rr.SeriesLines(names=f"separation {p} (m)"), static=True)
            s.log(L.loss_of_well_clear(p), rr.SeriesLines(names=f"LoWC {p} (0/1)", colors=[(255, 160, 0)]),
                  static=True)
            s.log(L.nmac(p), rr.SeriesLines(names=f"NMAC {p} (0/1)", colors=[(220, 0, 0)]), static=True)
        if self._send_blueprint:
            s.send_blueprint(blueprint(ids))
        self.log_tick(world)

    # -- every sample -------------------------------------------------------------------------
    def log_tick(self, world: World) -> None:
        """Record sample k = world.k (truth, separation, status) and the commands of step k-1.

        Call it once per sample: after ``start`` (k = 0) and after every ``world.step``. A repeated
        call for the same k is ignored. Cheap: it buffers; every ``flush_every`` samples it sends.
        """
        k = world.k
        if self._last_k is not None and k <= self._last_k:
            return
        self._last_k = k
        if k > 0:  # the step that just ended, [t - dt, t): flown by the aircraft of sample k - 1
            for i in self._recorded_prev:
                if world.exit_k.get(i, k) < k:
                    continue  # its flight ended at k - 1 (it left the airspace): not flown on
                a = world.ac[i]
                self._cmd_k[i].append(k - 1)
                self._issued[i].append(a.last_issued)
                self._in_effect[i].append(a.in_effect)
        # this sample's aircraft: those flying, and one whose flight ends here (RunResult.flights)
        now = set(world.flying) | {i for i, ke in world.exit_k.items() if ke == k}
        for i in sorted(now):
            a = world.ac[i]
            self._k[i].append(k)
            self._state[i].append((a.x, a.y, a.z, a.sigma))
            self._trails.setdefault(i, []).append((a.x, a.y))
            self._tlen[i].append(len(self._trails[i]))
        self._cleared += [(k, i) for i in sorted(self._recorded_prev - now)]
        self._recorded_prev = now
        self._samples += 1
        if self._samples >= self.flush_every:
            self.flush()

    def flush(self) -> None:
        """Send the buffered samples to the recording, in columns."""
        s, dt = self.stream, self._dt
        pos, vel, at = {}, {}, {}
        for i in self._ids:
            if self._cmd_k[i]:
                idx = [rr.TimeColumn(L.TIMELINE, duration=dt * np.asarray(self._cmd_k[i], dtype=float))]
                s.send_columns(L.command_issued(i), indexes=idx,
                               columns=rr.Scalars.columns(scalars=np.degrees(self._issued[i])))
                s.send_columns(L.command_in_effect(i), indexes=idx,
                               columns=rr.Scalars.columns(scalars=np.degrees(self._in_effect[i])))
            if not self._k[i]:
                continue
            ks = np.asarray(self._k[i])
            times = dt * ks.astype(float)
            n = len(ks)
            st = np.asarray(self._state[i])
            pos[i] = st[:, :3]
            vel[i] = self._speed[i] * np.stack([np.cos(st[:, 3]), np.sin(st[:, 3]), np.zeros(n)], axis=1)
            at[i] = {int(kk): r for r, kk in enumerate(ks)}
            c = L.colour(i)
            s.send_columns(L.position(i), indexes=[rr.TimeColumn(L.TIMELINE, duration=times)],
                           columns=rr.Points2D.columns(positions=st[:, :2], colors=[c] * n, radii=[-6.0] * n,
                                                       labels=[f"AC{i}"] * n))
            trail = np.asarray(self._trails[i])
            rows = [r for r, m in enumerate(self._tlen[i]) if m > 1]  # a trail needs two points
            if rows:
                s.send_columns(L.trail(i), indexes=[rr.TimeColumn(L.TIMELINE, duration=times[rows])],
                               columns=rr.LineStrips2D.columns(strips=[trail[: self._tlen[i][r]] for r in rows],
                                                               colors=[c] * len(rows), radii=[-1.5] * len(rows)))
        for i, j in combinations(sorted(pos), 2):  # world.metrics, sample by sample on the true states
            common = sorted(set(at[i]) & set(at[j]))  # the samples both fly
            if not common:
                continue
            ri, rj = [at[i][kk] for kk in common], [at[j][kk] for kk in common]
            idx = [rr.TimeColumn(L.TIMELINE, duration=dt * np.asarray(common, dtype=float))]
            p = metrics.pair_key(i, j)
            pi, pj = pos[i][ri], pos[j][rj]
            sep = metrics.horizontal_separation(pi, pj)
            lowc = metrics.well_clear_violation(pi, vel[i][ri], pj, vel[j][rj])
            nm = metrics.nmac(pi, pj)
            s.send_columns(L.separation(p), indexes=idx, columns=rr.Scalars.columns(scalars=sep))
            s.send_columns(L.loss_of_well_clear(p), indexes=idx,
                           columns=rr.Scalars.columns(scalars=lowc.astype(float)))
            s.send_columns(L.nmac(p), indexes=idx, columns=rr.Scalars.columns(scalars=nm.astype(float)))
        for k, i in self._cleared:  # its flight is over: off the map from the next sample on
            s.set_time(L.TIMELINE, duration=dt * k)
            s.log(L.position(i), rr.Clear(recursive=False))
            s.log(L.trail(i), rr.Clear(recursive=False))
        self._reset_buffers()

    def close(self) -> None:
        """Send what is buffered; if this recorder opened the file, finalize it (footer written)."""
        self.flush()
        self.stream.flush()
        if self._owns_stream:
            self.stream.disconnect()
