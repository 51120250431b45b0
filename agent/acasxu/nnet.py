"""Loader and evaluator for the ACAS Xu ``.nnet`` networks (Katz et al., CAV 2017).

The network files are NOT part of this repository. They live in a folder chosen by
:func:`network_dir` (default ``../shared/acasxu`` next to the repository root) and come from the
``nnet/`` folder of ``guykatzz/ReluplexCav2017`` (CC BY 4.0: credit Katz, Barrett, Dill, Julian &
Kochenderfer, CAV 2017, and Julian et al., DASC 2016). Everything here follows that folder's
``README.md`` (referred to below as "README"):

* file layout: README "``.nnet`` layout" (sisl/NNet ``README.md``, ReluplexCav2017 ``nnet/nnet.cpp``);
* evaluation (clip, normalise, ReLU on all but the last layer, de-normalise the output):
  README ".nnet layout", last paragraphs (nnet.cpp ``evaluate_network``);
* advisory order, argmin rule and turn rates: README "Outputs and advisory choice";
* file indices X (previous advisory + 1) and Y (tau index + 1): README "File indices X and Y".

These networks are an early research prototype, not the certified ACAS Xu logic (README, top).
"""
from __future__ import annotations

import hashlib
import math
import operator
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = [
    "ADVISORIES",
    "TURN_RATES_DEG",
    "TAUS_S",
    "NUM_INPUTS",
    "NUM_OUTPUTS",
    "ENV_VAR",
    "SHA256SUMS_NAME",
    "NNetFormatError",
    "NNet",
    "load_nnet",
    "network_dir",
    "network_filename",
    "NetworkBank",
]

# README "Outputs and advisory choice": output order 0 COC, 1 weak left, 2 weak right,
# 3 strong left, 4 strong right. The advisory is the argmin (lower score is better).
ADVISORIES: tuple[str, ...] = ("COC", "WL", "WR", "SL", "SR")
# README "Outputs and advisory choice": 0, +1.5, -1.5, +3.0, -3.0 deg/s; positive = counter-clockwise
# (left) turn. Indexed like ADVISORIES.
TURN_RATES_DEG: tuple[float, ...] = (0.0, 1.5, -1.5, 3.0, -3.0)
# README "File indices X and Y": tau (s, time to loss of vertical separation) for Y = index + 1
# (PolicyViz.jl ``viz_policy_constants.jl``). tau = 0 (Y=1) is co-altitude, the choice for purely
# horizontal encounters.
TAUS_S: tuple[float, ...] = (0.0, 1.0, 5.0, 10.0, 20.0, 40.0, 60.0, 80.0, 100.0)

# README "Inputs": rho (ft), theta (rad), psi (rad), v_own (ft/s), v_int (ft/s); five scores out.
NUM_INPUTS = 5
NUM_OUTPUTS = 5

ENV_VAR = "DAA_ACASXU_DIR"
SHA256SUMS_NAME = "SHA256SUMS"
_SOURCE_HINT = (
    "Get the 45 files ACASXU_run2a_X_Y_batch_2000.nnet from the nnet/ folder of the "
    "guykatzz/ReluplexCav2017 repository (CC BY 4.0; byte-identical copies are in "
    "NeuralNetworkVerification/Marabou resources/nnet/acasxu), put them in one folder and pass "
    f"that folder explicitly or set {ENV_VAR}. Do not copy them into this repository."
)


class NNetFormatError(ValueError):
    """A ``.nnet`` file (or its checksum list) is malformed, truncated or does not match."""


# ---------------------------------------------------------------------------------------------
# Parsing
# ---------------------------------------------------------------------------------------------

# One value: a decimal number, or nan/inf spelled out (accepted by the tokenizer only so that the
# error message can say "non-finite" rather than "non-numeric").
_TOKEN_RE = re.compile(
    r"[+-]?(?:(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|nan|inf(?:inity)?)", re.IGNORECASE
)


class _Lines:
    """The data lines of a file (header comments and blank lines dropped), with line numbers."""

    def __init__(self, text: str, where: str) -> None:
        self.where = where
        self._items: list[tuple[int, str]] = []
        in_header = True
        all_lines = text.splitlines()
        for lineno, raw in enumerate(all_lines, start=1):
            s = raw.strip()
            if in_header and s.startswith("//"):
                continue
            in_header = False
            if s:
                self._items.append((lineno, s))
        self._pos = 0
        self._last_lineno = len(all_lines)

    def error(self, msg: str, lineno: int | None = None) -> NNetFormatError:
        loc = f"{self.where}: line {lineno}" if lineno is not None else self.where
        return NNetFormatError(f"{loc}: {msg}")

    def next_values(self, what: str, count: int | None = None) -> tuple[int, list[float]]:
        if self._pos >= len(self._items):
            raise self.error(
                f"file ends (after line {self._last_lineno}) where {what} was expected: "
                "truncated file or missing rows"
            )
        lineno, s = self._items[self._pos]
        self._pos += 1
        tokens = s.split(",")
        if tokens and tokens[-1].strip() == "":  # the format ends every line with a comma
            tokens.pop()
        if not tokens:
            raise self.error(f"empty line where {what} was expected", lineno)
        values: list[float] = []
        for i, tok in enumerate(tokens, start=1):
            tok = tok.strip()
            if not _TOKEN_RE.fullmatch(tok):
                raise self.error(f"non-numeric value {tok[:40]!r} (item {i}) in {what}", lineno)
            v = float(tok)
            if not math.isfinite(v):
                raise self.error(f"non-finite value {tok!r} (item {i}) in {what}", lineno)
            values.append(v)
        if count is not None and len(values) != count:
            raise self.error(f"{what} should have {count} values, found {len(values)}", lineno)
        return lineno, values

    def next_ints(self, what: str, count: int | None = None) -> tuple[int, list[int]]:
        lineno, values = self.next_values(what, count)
        out = []
        for v in values:
            if v != int(v):
                raise self.error(f"{what} must be integers, found {v!r}", lineno)
            out.append(int(v))
        return lineno, out

    def expect_end(self) -> None:
        if self._pos < len(self._items):
            lineno, s = self._items[self._pos]
            extra = len(self._items) - self._pos
            raise self.error(
                f"unexpected extra content after the last layer ({extra} more line(s)), "
                f"starting with {s[:40]!r}",
                lineno,
            )


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _parse_nnet(text: str, path: Path) -> "NNet":
    lines = _Lines(text, str(path))

    ln, header = lines.next_ints("the header line 'numLayers, numInputs, numOutputs, maxLayerSize'", 4)
    num_layers, num_inputs, num_outputs, max_layer = header
    if min(header) < 1:
        raise lines.error(f"header counts must be positive, found {header}", ln)

    ln, sizes = lines.next_ints("the layer sizes line", num_layers + 1)
    if min(sizes) < 1:
        raise lines.error(f"layer sizes must be positive, found {sizes}", ln)
    if sizes[0] != num_inputs or sizes[-1] != num_outputs:
        raise lines.error(
            f"layer sizes {sizes} disagree with the header (numInputs={num_inputs}, "
            f"numOutputs={num_outputs})",
            ln,
        )
    if max(sizes) != max_layer:
        raise lines.error(
            f"largest layer size {max(sizes)} disagrees with the header's maxLayerSize={max_layer}", ln
        )

    lines.next_ints("the 'symmetric' flag line", 1)  # README: always 0, ignored

    ln_min, in_min = lines.next_values("the input minimums line", num_inputs)
    ln_max, in_max = lines.next_values("the input maximums line", num_inputs)
    bad = [i for i in range(num_inputs) if in_min[i] > in_max[i]]
    if bad:
        raise lines.error(f"input minimum exceeds maximum for input(s) {bad}", ln_max)
    _, means = lines.next_values("the means line (inputs then output)", num_inputs + 1)
    ln, ranges = lines.next_values("the ranges line (inputs then output)", num_inputs + 1)
    if any(r == 0.0 for r in ranges):
        raise lines.error(f"ranges must be non-zero, found {ranges}", ln)

    weights: list[np.ndarray] = []
    biases: list[np.ndarray] = []
    for k in range(num_layers):
        n_in, n_out = sizes[k], sizes[k + 1]
        rows = [
            lines.next_values(f"layer {k + 1} weight row {r + 1} of {n_out}", n_in)[1]
            for r in range(n_out)
        ]
        bias = [
            lines.next_values(f"layer {k + 1} bias {r + 1} of {n_out}", 1)[1][0] for r in range(n_out)
        ]
        weights.append(_readonly(np.array(rows, dtype=np.float64).reshape(n_out, n_in)))
        biases.append(_readonly(np.array(bias, dtype=np.float64)))
    lines.expect_end()

    return NNet(
        path=path,
        layer_sizes=tuple(sizes),
        input_min=_readonly(np.array(in_min, dtype=np.float64)),
        input_max=_readonly(np.array(in_max, dtype=np.float64)),
        means=_readonly(np.array(means, dtype=np.float64)),
        ranges=_readonly(np.array(ranges, dtype=np.float64)),
        weights=tuple(weights),
        biases=tuple(biases),
    )


def _decode(data: bytes, path: Path) -> str:
    try:
        return data.decode("ascii")
    except UnicodeDecodeError as exc:
        raise NNetFormatError(
            f"{path}: not a text .nnet file (non-ASCII byte at offset {exc.start})"
        ) from None


def load_nnet(path: str | os.PathLike) -> "NNet":
    """Read and check one ``.nnet`` file. Raises NNetFormatError (naming the file) if malformed."""
    p = Path(path)
    data = p.read_bytes()  # FileNotFoundError names the file
    return _parse_nnet(_decode(data, p), p)


# ---------------------------------------------------------------------------------------------
# The network
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class NNet:
    """One fully connected ReLU network, as read from a ``.nnet`` file.

    ``weights[k]`` is (out x in) as in the file; ``means``/``ranges`` hold the input values followed
    by the single output value (README ".nnet layout", lines 7-8). All arrays are read-only.
    """

    path: Path
    layer_sizes: tuple[int, ...]
    input_min: np.ndarray
    input_max: np.ndarray
    means: np.ndarray
    ranges: np.ndarray
    weights: tuple[np.ndarray, ...]
    biases: tuple[np.ndarray, ...]
    _wt: tuple[np.ndarray, ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        sizes = self.layer_sizes
        n_in = sizes[0]
        where = str(self.path)
        if len(self.weights) != len(sizes) - 1 or len(self.biases) != len(sizes) - 1:
            raise NNetFormatError(f"{where}: {len(sizes) - 1} layers expected")
        for k, (w, b) in enumerate(zip(self.weights, self.biases)):
            if w.shape != (sizes[k + 1], sizes[k]) or b.shape != (sizes[k + 1],):
                raise NNetFormatError(f"{where}: layer {k + 1} has wrong dimensions {w.shape}/{b.shape}")
        for name, arr, n in (
            ("input_min", self.input_min, n_in),
            ("input_max", self.input_max, n_in),
            ("means", self.means, n_in + 1),
            ("ranges", self.ranges, n_in + 1),
        ):
            if arr.shape != (n,):
                raise NNetFormatError(f"{where}: {name} should have {n} values, has shape {arr.shape}")
        # Contiguous transposes for the batched forward pass h @ W.T.
        object.__setattr__(
            self, "_wt", tuple(np.ascontiguousarray(w.T) for w in self.weights)
        )

    @property
    def num_inputs(self) -> int:
        return self.layer_sizes[0]

    @property
    def num_outputs(self) -> int:
        return self.layer_sizes[-1]

    @property
    def name(self) -> str:
        return self.path.name

    def _as_inputs(self, x) -> tuple[np.ndarray, bool]:
        a = np.asarray(x, dtype=np.float64)
        n = self.num_inputs
        single = a.ndim == 1
        if not ((single and a.shape == (n,)) or (a.ndim == 2 and a.shape[1] == n)):
            raise ValueError(f"{self.name}: inputs must have shape ({n},) or (B, {n}), got {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError(f"{self.name}: inputs must be finite, got {a!r}")
        return a, single

    def _normalize(self, a: np.ndarray) -> np.ndarray:
        n = self.num_inputs
        return (np.minimum(np.maximum(a, self.input_min), self.input_max) - self.means[:n]) / self.ranges[:n]

    def _forward(self, h: np.ndarray, single: bool) -> np.ndarray:
        last = len(self.weights) - 1
        if single:  # matrix-vector products: fastest for one input
            for k, (w, b) in enumerate(zip(self.weights, self.biases)):
                h = np.dot(w, h) + b
                if k != last:
                    h = np.maximum(h, 0.0)
            return h
        for k, (wt, b) in enumerate(zip(self._wt, self.biases)):
            h = h @ wt
            h += b
            if k != last:
                np.maximum(h, 0.0, out=h)
        return h

    def normalize_inputs(self, x) -> np.ndarray:
        """Clip raw inputs to [input_min, input_max], then (x - mean) / range. Shape kept."""
        a, _ = self._as_inputs(x)
        return self._normalize(a)

    def forward_normalized(self, xn) -> np.ndarray:
        """Forward pass on already-normalised inputs; returns the normalised output ``y``.

        ReLU after every layer except the last (README ".nnet layout").
        """
        a, single = self._as_inputs(xn)
        return self._forward(a, single)

    def evaluate_normalized_output(self, x) -> np.ndarray:
        """Raw inputs -> normalised network output ``y`` (before the output affine map)."""
        a, single = self._as_inputs(x)
        return self._forward(self._normalize(a), single)

    def evaluate(self, x) -> np.ndarray:
        """Raw inputs (5,) or (B, 5) -> scores (5,) or (B, 5): ``y * range_out + mean_out``.

        Lower is better; the advisory is the argmin (README "Outputs and advisory choice").
        """
        a, single = self._as_inputs(x)
        y = self._forward(self._normalize(a), single)
        return y * self.ranges[-1] + self.means[-1]

    def advise(self, x):
        """Index into ADVISORIES of the lowest score: an int for one input, an int array for a batch."""
        s = self.evaluate(x)
        if s.ndim == 1:
            return int(np.argmin(s))
        return np.argmin(s, axis=1)


# ---------------------------------------------------------------------------------------------
# The folder and the bank of 45 networks
# ---------------------------------------------------------------------------------------------


def network_filename(prev_adv: int, tau_index: int = 0) -> str:
    """``ACASXU_run2a_{X}_{Y}_batch_2000.nnet`` with X = prev_adv + 1, Y = tau_index + 1 (README)."""
    x = _check_index(prev_adv, len(ADVISORIES), "prev_adv")
    y = _check_index(tau_index, len(TAUS_S), "tau_index")
    return f"ACASXU_run2a_{x + 1}_{y + 1}_batch_2000.nnet"


def _check_index(value, n: int, what: str) -> int:
    if isinstance(value, bool):
        raise TypeError(f"{what} must be an integer, not bool")
    i = operator.index(value)
    if not 0 <= i < n:
        raise ValueError(f"{what} must be in 0..{n - 1}, got {i}")
    return i


def _all_filenames() -> list[str]:
    return [network_filename(a, t) for a in range(len(ADVISORIES)) for t in range(len(TAUS_S))]


def _default_dir() -> Path:
    return Path(__file__).resolve().parents[2] / ".." / "shared" / "acasxu"


def network_dir(cli_value: str | os.PathLike | None = None) -> Path:
    """The folder holding the 45 networks.

    Order: ``cli_value`` if given (non-empty), else the environment variable ``DAA_ACASXU_DIR``,
    else ``../shared/acasxu`` relative to the repository root. Raises FileNotFoundError, saying where
    to get the files, if the folder does not exist or lacks any of the 45 files.
    """
    if cli_value is not None and str(cli_value) != "":
        chosen, source = Path(cli_value).expanduser(), "the given value"
    elif os.environ.get(ENV_VAR):
        chosen, source = Path(os.environ[ENV_VAR]).expanduser(), f"${ENV_VAR}"
    else:
        chosen, source = _default_dir(), "the default (../shared/acasxu next to the repository)"
    folder = chosen.resolve()
    if not folder.is_dir():
        raise FileNotFoundError(
            f"ACAS Xu network folder {folder} (from {source}) does not exist or is not a folder. "
            + _SOURCE_HINT
        )
    missing = [n for n in _all_filenames() if not (folder / n).is_file()]
    if missing:
        shown = ", ".join(missing[:3]) + (f" and {len(missing) - 3} more" if len(missing) > 3 else "")
        raise FileNotFoundError(
            f"ACAS Xu network folder {folder} (from {source}) lacks {len(missing)} of the 45 "
            f"network files: {shown}. " + _SOURCE_HINT
        )
    return folder


def _read_sha256sums(path: Path) -> dict[str, str]:
    sums: dict[str, str] = {}
    text = _decode(path.read_bytes(), path)
    for lineno, raw in enumerate(text.splitlines(), start=1):
        s = raw.strip()
        if not s or s.startswith("#"):
            continue
        m = re.fullmatch(r"([0-9a-fA-F]{64}) [ *](.+)", s)
        if not m:
            raise NNetFormatError(f"{path}: line {lineno}: not a 'sha256  filename' line: {s[:60]!r}")
        sums[m.group(2).strip()] = m.group(1).lower()
    return sums


# Parsed networks by (file, SHA-256 of its bytes), for the life of the process: every run builds
# its own bank, and parsing the text was about a fifth of an ACAS Xu run in a sweep worker. A file
# whose bytes changed is parsed again; its bytes are read (and checked against SHA256SUMS) each time.
_PARSED: dict[tuple[str, str], "NNet"] = {}


def _parse_cached(data: bytes, digest: str, path: Path) -> "NNet":
    key = (str(path.resolve()), digest)
    net = _PARSED.get(key)
    if net is None:
        net = _PARSED[key] = _parse_nnet(_decode(data, path), path)  # read-only arrays: safe to share
    return net


class NetworkBank:
    """The 45 networks of one folder, loaded lazily and cached.

    ``get(prev_adv, tau_index)`` returns network ``X_Y`` with X = prev_adv + 1 (previous advisory,
    index into ADVISORIES) and Y = tau_index + 1 (index into TAUS_S) (README "File indices X and Y").
    If the folder holds ``SHA256SUMS`` and ``verify`` is true, each file is checked against it when
    loaded; a mismatch, or a file it does not list, raises NNetFormatError naming the file.
    """

    def __init__(self, directory: str | os.PathLike, *, verify: bool = True) -> None:
        self.directory = Path(directory)
        self.verify = verify
        self._cache: dict[tuple[int, int], NNet] = {}
        self._sums: dict[str, str] | None = None
        self._sums_loaded = False

    def __repr__(self) -> str:
        return f"NetworkBank({str(self.directory)!r}, loaded={len(self._cache)}/45)"

    def path_for(self, prev_adv: int, tau_index: int = 0) -> Path:
        return self.directory / network_filename(prev_adv, tau_index)

    def _checksums(self) -> dict[str, str] | None:
        if not self._sums_loaded:
            p = self.directory / SHA256SUMS_NAME
            self._sums = _read_sha256sums(p) if p.is_file() else None
            self._sums_loaded = True
        return self._sums

    def get(self, prev_adv: int, tau_index: int = 0) -> NNet:
        key = (_check_index(prev_adv, len(ADVISORIES), "prev_adv"),
               _check_index(tau_index, len(TAUS_S), "tau_index"))
        net = self._cache.get(key)
        if net is not None:
            return net
        path = self.path_for(*key)
        if not path.is_file():
            raise FileNotFoundError(f"ACAS Xu network file {path} not found. " + _SOURCE_HINT)
        data = path.read_bytes()
        digest = hashlib.sha256(data).hexdigest()
        sums = self._checksums() if self.verify else None
        if sums is not None:
            expected = sums.get(path.name)
            if expected is None:
                raise NNetFormatError(
                    f"{path}: not listed in {self.directory / SHA256SUMS_NAME}; cannot verify it"
                )
            if digest != expected:
                raise NNetFormatError(
                    f"{path}: SHA256 {digest} does not match {expected} in "
                    f"{self.directory / SHA256SUMS_NAME}"
                )
        net = _parse_cached(data, digest, path)
        if net.num_inputs != NUM_INPUTS or net.num_outputs != NUM_OUTPUTS:
            raise NNetFormatError(
                f"{path}: expected {NUM_INPUTS} inputs and {NUM_OUTPUTS} outputs, "
                f"found {net.num_inputs} and {net.num_outputs}"
            )
        self._cache[key] = net
        return net

    def load_all(self) -> list[NNet]:
        """Load (and verify) all 45 networks now, e.g. to fail fast at start-up."""
        return [self.get(a, t) for a in range(len(ADVISORIES)) for t in range(len(TAUS_S))]
