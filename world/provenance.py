"""What produced a result file: code version, time, library versions, the network set's checksum.

Written beside the metrics of every `daa run --out` and `daa-world --out` file, and in a table's
settings, so that a number can be traced to the code and data that made it.
"""
from __future__ import annotations

import datetime as _dt
import hashlib
import os
import platform
import subprocess
from importlib import metadata
from pathlib import Path

PACKAGE = "daa-mpc"
LIBRARIES = ("numpy", "casadi", "daqp", "eclipse-zenoh", "msgpack", "pydantic")
ACASXU_ENV = "DAA_ACASXU_DIR"  # the network folder setting (agent/acasxu/nnet.py reads the same)
_REPO = Path(__file__).resolve().parents[1]


def _version(dist: str) -> str | None:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def package_version() -> str | None:
    """This package's installed version (no git, no time stamp: cheap enough for --version)."""
    return _version(PACKAGE)


def git_state(repo: Path = _REPO) -> dict:
    """The commit of a source checkout and whether it has uncommitted changes (None outside git)."""
    try:
        commit = subprocess.run(["git", "-C", str(repo), "rev-parse", "HEAD"], capture_output=True, text=True,
                                timeout=5).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(repo), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}
    return {"commit": commit or None, "dirty": bool(dirty) if commit else None}


def acasxu_checksum(folder: str | os.PathLike | None = None) -> str | None:
    """SHA-256 of the network folder's SHA256SUMS file (None without one)."""
    folder = folder or os.environ.get(ACASXU_ENV) or (_REPO.parent / "shared" / "acasxu")
    p = Path(folder) / "SHA256SUMS"
    return hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else None


def provenance() -> dict:
    return {"package": PACKAGE, "version": package_version(), "git": git_state(),
            "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            "python": platform.python_version(), "libraries": {d: _version(d) for d in LIBRARIES},
            "acasxu_sha256sums_sha256": acasxu_checksum()}
