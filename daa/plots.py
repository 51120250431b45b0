"""Paper-style figures: trajectory panels (2x2 geometries), delay policies compared, separation
against time, MPC computation time per encounter.

The plotting functions take run results or anything with the same ``times``, ``states`` and
``planned`` (per aircraft id, columns x, y in m), e.g. ``daa.figures.TrajView`` read from runs.jsonl."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: works on headless machines
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

RHO_M = 1.8 * 1852.0  # the MPC's soft separation, drawn as a reference line (paper §IV)
KM = 1000.0


def _traj_axes(ax, res, title: str) -> None:
    for i, st in sorted(res.states.items()):
        line, = ax.plot(st[:, 0] / KM, st[:, 1] / KM, lw=1.4, label=f"AC{i}")
        pl = res.planned[i]
        ax.plot(pl[:, 0] / KM, pl[:, 1] / KM, ":", color=line.get_color(), lw=0.8)
        ax.plot(st[0, 0] / KM, st[0, 1] / KM, "o", color=line.get_color(), ms=3)
    # mark the closest approach
    ids = sorted(res.states)
    if len(ids) >= 2:
        a, b = res.states[ids[0]], res.states[ids[1]]
        k = int(np.argmin(np.hypot(a[:, 0] - b[:, 0], a[:, 1] - b[:, 1])))
        ax.plot([a[k, 0] / KM, b[k, 0] / KM], [a[k, 1] / KM, b[k, 1] / KM], "k--", lw=0.8)
    ax.set_title(title, fontsize=9)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("east (km)", fontsize=8)
    ax.set_ylabel("north (km)", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.grid(alpha=0.3)


def trajectory_panels(results: list, titles: list[str], path: Path, suptitle: str = "") -> Path:
    """Up to four runs as the paper's 2x2 panels (45, 90, 135, 180 deg)."""
    fig, axes = plt.subplots(2, 2, figsize=(9, 8))
    for ax, res, title in zip(axes.flat, results, titles):
        _traj_axes(ax, res, title)
    for ax in list(axes.flat)[len(results):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=8)
    if suptitle:
        fig.suptitle(suptitle, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def separation_plot(results: list, labels: list[str], path: Path, title: str = "") -> Path:
    """Horizontal separation against time for each run, with the minimum, the mean and rho.
    (Runs are named in the legend only when there are at most 8 of them.)"""
    fig, ax = plt.subplots(figsize=(8, 4.5))
    seps = []
    for res, lab in zip(results, labels):
        ids = sorted(res.states)
        a, b = res.states[ids[0]], res.states[ids[1]]
        sep = np.hypot(a[:, 0] - b[:, 0], a[:, 1] - b[:, 1])
        seps.append(sep)
        ax.plot(res.times, sep / 1852.0, lw=0.8, alpha=0.7, label=lab if len(results) <= 8 else None)
    if len(seps) > 1:
        n = min(len(s) for s in seps)
        stack = np.stack([s[:n] for s in seps])
        ax.plot(results[0].times[:n], stack.min(0) / 1852.0, "r-", lw=1.8, label="minimum")
        ax.plot(results[0].times[:n], stack.mean(0) / 1852.0, "k-", lw=1.8, label="mean")
    ax.axhline(RHO_M / 1852.0, color="k", ls="--", lw=1, label="rho = 1.8 NM")
    ax.set_ylim(0, 8)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("horizontal separation (NM)")
    ax.legend(fontsize=7, ncol=2)
    ax.grid(alpha=0.3)
    if title:
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def aircraft_label(res, ac_id: int) -> str:
    """``AC2 (mpc)`` or ``AC1 (unequipped)``, from the run's recorded scenario."""
    sc = res.scenario if isinstance(res.scenario, dict) else {}
    spec = next((a for a in sc.get("aircraft", []) if a.get("id") == ac_id), {})
    if not spec:
        return f"AC{ac_id}"
    if not spec.get("equipped", False):
        return f"AC{ac_id} (unequipped)"
    return f"AC{ac_id} ({spec.get('logic') or sc.get('logic', 'equipped')})"


def run_figure_axes(res, title: str = ""):
    """The figure of ``run_figure``, not saved: map, a zoom on the closest approach, the turn rates
    issued and in effect (after each aircraft's delay), separation. Distances in km throughout."""
    fig, axes = plt.subplots(2, 2, figsize=(11, 8.5))
    _traj_axes(axes[0, 0], res, "trajectories (dotted: planned)")
    ids = sorted(res.states)
    a, b = res.states[ids[0]], res.states[ids[-1]]
    sep = np.hypot(a[:, 0] - b[:, 0], a[:, 1] - b[:, 1])
    k = int(np.argmin(sep))
    _traj_axes(axes[0, 1], res, f"closest approach {sep[k] / KM:.2f} km at t = {res.times[k]:.0f} s")
    for ax in axes[0]:  # every aircraft named on both maps
        handles = [h for h in ax.get_lines() if h.get_label().startswith("AC")]
        for h in handles:
            h.set_label(aircraft_label(res, int(h.get_label()[2:].split()[0])))
        ax.legend(handles=handles, fontsize=7, loc="best")
    cx, cy = (a[k, 0] + b[k, 0]) / 2 / KM, (a[k, 1] + b[k, 1]) / 2 / KM
    axes[0, 1].set_aspect("equal", adjustable="box")
    axes[0, 1].set_xlim(cx - 8, cx + 8)
    axes[0, 1].set_ylim(cy - 8, cy + 8)
    ax = axes[1, 0]
    delays = getattr(res, "delays_s", {}) or {}
    for i in ids:
        line, = ax.step(res.times[:-1], np.degrees(res.issued[i]), where="post", lw=0.8, alpha=0.6,
                        label=f"AC{i} issued")
        d = delays.get(i)
        ax.step(res.times[:-1], np.degrees(res.applied[i]), where="post", lw=1.4, color=line.get_color(),
                label=f"AC{i} in effect" + ("" if d is None else f" (delay {d:g} s)"))
    ax.set_title("turn rate: issued, and in effect after the response delay", fontsize=9)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("turn rate (deg/s, + = left)")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    ax = axes[1, 1]
    ax.plot(res.times, sep / KM, "k-", lw=1.2)
    ax.axhline(RHO_M / KM, color="b", ls="--", lw=1, label=f"rho = 1.8 NM = {RHO_M / KM:.2f} km (MPC)")
    ax.axhline(1219.2 / KM, color="r", ls=":", lw=1, label="DMOD 4000 ft = 1.22 km (DO-365)")
    ax.set_ylim(0, max(15.0, float(sep.max() / KM) * 0.3))
    ax.set_xlabel("time (s)")
    ax.set_ylabel("horizontal separation (km)")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def run_figure(res, path: Path, title: str = "") -> Path:
    """One run on one page (``run_figure_axes``), written to ``path``."""
    fig = run_figure_axes(res, title)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return Path(path)


def policy_panels(first: list, second: list, titles: list[str], path: Path, suptitle: str = "",
                  labels: tuple[str, str] = ("π_common", "π_delay")) -> Path:
    """The paper's figure 3: per geometry (2x2), the runs of one policy dashed, the other solid."""
    fig, axes = plt.subplots(2, 2, figsize=(9, 8))
    for ax, ra, rb, title in zip(axes.flat, first, second, titles):
        for n, i in enumerate(sorted(rb.states)):
            color = f"C{n}"
            a, b = ra.states[i], rb.states[i]
            ax.plot(a[:, 0] / KM, a[:, 1] / KM, "--", color=color, lw=1.2, label=f"AC{i} {labels[0]}")
            ax.plot(b[:, 0] / KM, b[:, 1] / KM, "-", color=color, lw=1.4, label=f"AC{i} {labels[1]}")
            pl = rb.planned[i]
            ax.plot(pl[:, 0] / KM, pl[:, 1] / KM, ":", color="0.5", lw=0.7)
        ax.set_title(title, fontsize=9)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("east (km)", fontsize=8)
        ax.set_ylabel("north (km)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(first):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7)
    if suptitle:
        fig.suptitle(suptitle, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def solve_time_bars(groups: dict[str, dict[str, list[float]]], path: Path, simulated_s: float | None = None,
                    title: str = "") -> Path:
    """MPC computation time per encounter: ``groups[logic][encounter] = [seconds per aircraft-run]``;
    bars are the means, whiskers min to max; the dashed line is the simulated time (real time)."""
    encounters = sorted({e for g in groups.values() for e in g},
                        key=lambda e: tuple(float(x) for x in e.replace(" deg", "").replace(" kt", "").split(", ")))
    fig, ax = plt.subplots(figsize=(9, 4.5))
    width = 0.8 / max(1, len(groups))
    x = np.arange(len(encounters))
    for n, (logic, g) in enumerate(sorted(groups.items())):
        mean = np.array([np.mean(g[e]) if g.get(e) else np.nan for e in encounters])
        lo = np.array([mean[k] - np.min(g[e]) if g.get(e) else 0.0 for k, e in enumerate(encounters)])
        hi = np.array([np.max(g[e]) - mean[k] if g.get(e) else 0.0 for k, e in enumerate(encounters)])
        runs = sum(len(v) for v in g.values())
        ax.bar(x + (n - (len(groups) - 1) / 2) * width, mean, width, yerr=[lo, hi], capsize=3,
               label=f"{logic} ({runs} aircraft-runs)")
    if simulated_s:
        ax.axhline(simulated_s, color="k", ls="--", lw=1, label=f"simulated time ({simulated_s:.0f} s)")
    ax.set_xticks(x, encounters, rotation=20, fontsize=8)
    ax.set_ylabel("computation time per aircraft for the run (s)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, axis="y")
    if title:
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)
