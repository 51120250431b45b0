"""What produced a result file: code version, time, library versions, the network set's checksum.

Written beside the metrics of every `daa run --out` and `daa-world --out` file, and in a table's
settings, so that a number can be traced to the code and data that made it.
"""
from __future__ import annotations

import datetime as _dt
import functools
import hashlib
import os
import platform
import subprocess
from importlib import metadata
from pathlib import Path

PACKAGE = "daa-mpc"
LIBRARIES = ("numpy", "casadi", "daqp", "numba", "eclipse-zenoh", "msgpack", "pydantic")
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
    p = Path(folder or acasxu_folder()) / "SHA256SUMS"
    return hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else None


CODE_PACKAGES = ("agent", "bus_schemas", "world", "daa")  # what determines a run's result
FINGERPRINT_HEX = 12  # hex digits of a fingerprint in a run key (48 bits)


@functools.lru_cache(maxsize=None)
def code_fingerprint(repo: Path = _REPO) -> str:
    """SHA-256 over the paths and contents of every .py and .toml file (the code, and the logic
    presets of bus_schemas/presets) of CODE_PACKAGES: any change of either changes it; a change of
    the README, tests or benchmarks does not."""
    h = hashlib.sha256()
    for pkg in CODE_PACKAGES:
        for f in sorted(f for f in (repo / pkg).rglob("*") if f.suffix in (".py", ".toml") and f.is_file()):
            h.update(str(f.relative_to(repo)).encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()[:FINGERPRINT_HEX]


def acasxu_folder() -> Path:
    """The network folder in effect: $DAA_ACASXU_DIR, else ../shared/acasxu beside the repository."""
    return Path(os.environ.get(ACASXU_ENV) or (_REPO.parent / "shared" / "acasxu"))


@functools.lru_cache(maxsize=None)
def _networks_fingerprint(folder: str, stamp: tuple) -> str:
    h = hashlib.sha256()
    for f in sorted(Path(folder).glob("*.nnet")):
        h.update(f.name.encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()[:FINGERPRINT_HEX]


def networks_fingerprint(folder: str | os.PathLike | None = None) -> str:
    """SHA-256 over the names and contents of the folder's .nnet files (a damaged or different
    network set gives another); cached while no file's size or time stamp changes."""
    folder = Path(folder) if folder else acasxu_folder()
    files = sorted(folder.glob("*.nnet")) if folder.is_dir() else []
    stamp = tuple((f.name, f.stat().st_size, f.stat().st_mtime_ns) for f in files)
    return _networks_fingerprint(str(folder.resolve()) if folder.is_dir() else str(folder), stamp)


# The CPU features that change floating-point results: NumPy's SIMD loops (AVX-512 has its own
# sin/cos/exp) and the BLAS kernel (OpenBLAS picks one per CPU family, each summing in its own order).
SIMD_FEATURES = ("SSE42", "AVX2", "FMA3", "AVX512F", "AVX512_SKX")


@functools.lru_cache(maxsize=None)
def machine() -> dict:
    """What the same code, libraries and seed can still differ by: the CPU, the SIMD features NumPy
    uses on it and the BLAS kernel chosen for it. The MPC amplifies a last-bit difference of one
    step into another trajectory, so a run is reproducible bit for bit only on a like machine
    (docs/concepts.md, *Conventions*)."""
    import numpy  # noqa: F401  (loads the BLAS that threadpoolctl then reports)
    from threadpoolctl import threadpool_info

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        from numpy._core._multiarray_umath import __cpu_features__ as feats
        simd = [f for f in SIMD_FEATURES if feats.get(f)]
    except ImportError:  # another NumPy layout: say so rather than guess
        simd = None
    blas = [{k: b.get(k) for k in ("internal_api", "version", "architecture")}
            for b in threadpool_info() if b.get("user_api") == "blas"]
    return {"cpu": cpu, "arch": platform.machine(), "numpy_simd": simd, "blas": blas}


def provenance() -> dict:
    return {"package": PACKAGE, "version": package_version(), "git": git_state(),
            "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            "python": platform.python_version(), "libraries": {d: _version(d) for d in LIBRARIES},
            "acasxu_sha256sums_sha256": acasxu_checksum(), "code_fingerprint": code_fingerprint(),
            "machine": machine()}
