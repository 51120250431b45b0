"""One result file per benchmark, named by what it measures; each measurement inside it carries
the code version it measured (issue 30: history inside the file, not in its name).

A file is ``{"what": ..., "measurements": [m, ...]}``, oldest first; ``record(path, data, what)``
appends one measurement, stamped with ``code_version`` (``git describe --always --dirty``: a
``-dirty`` suffix says the working tree had changes) and ``recorded_utc``. ``latest(path)`` is the
newest measurement. A file in the old one-measurement shape is read as a list of one.
"""
from __future__ import annotations

import datetime as _dt
import json
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def code_version() -> str:
    """The checkout's commit (``-dirty`` with uncommitted changes), or ``unknown`` outside git."""
    try:
        out = subprocess.run(["git", "describe", "--always", "--dirty", "--abbrev=12"], cwd=ROOT,
                             capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return out.stdout.strip() or "unknown"


def measurements(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    data = json.loads(path.read_text())
    if isinstance(data, dict) and isinstance(data.get("measurements"), list):
        return data["measurements"]
    return [data]


def latest(path: Path) -> dict:
    ms = measurements(path)
    if not ms:
        raise FileNotFoundError(f"{path}: no measurement recorded")
    return ms[-1]


def record(path: Path, data: dict, what: str) -> dict:
    """Append ``data`` to ``path`` as its newest measurement; the measurement as written."""
    path = Path(path)
    entry = {"code_version": code_version(),
             "recorded_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"), **data}
    ms = measurements(path) + [entry]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"what": what, "measurements": ms}, indent=1) + "\n")
    return entry
