"""ACAS Xu network loader, evaluator and input geometry.

The networks are read from the folder chosen by ``network_dir()`` (``$DAA_ACASXU_DIR``, else
``../shared/acasxu`` next to the repository); they are never copied into the repository. Malformed
variants are written to pytest's tmp_path only.
"""
from __future__ import annotations

import hashlib
import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest

from agent.acasxu import (
    ADVISORIES,
    ENV_VAR,
    FT_PER_M,
    M_PER_FT,
    TAUS_S,
    TURN_RATES_DEG,
    NetworkBank,
    NNetFormatError,
    acas_inputs,
    load_nnet,
    network_dir,
    network_filename,
    wrap_pi,
)
from agent.acasxu import nnet as nnet_mod


pytestmark = pytest.mark.needs_acasxu  # every test here reads the networks

TOL = 1e-6
REPO_ROOT = Path(__file__).resolve().parents[1]
NET_1_1 = "ACASXU_run2a_1_1_batch_2000.nnet"
SR = ADVISORIES.index("SR")
SL = ADVISORIES.index("SL")


@pytest.fixture(scope="module")
def acas_dir() -> Path:
    return network_dir()


@pytest.fixture(scope="module")
def bank(acas_dir) -> NetworkBank:
    return NetworkBank(acas_dir)


@pytest.fixture(scope="module")
def vectors(acas_dir) -> list[dict]:
    data = json.loads((acas_dir / "test_vectors.json").read_text())
    return data["vectors"]


@pytest.fixture(scope="module")
def real_lines(acas_dir) -> list[str]:
    return (acas_dir / NET_1_1).read_text().splitlines(keepends=True)


# --------------------------------------------------------------------------------------------
# Reference vectors
# --------------------------------------------------------------------------------------------


def _case_net(bank, v):
    net = bank.get(v["prev_adv_index_X"] - 1, v["tau_index_Y"] - 1)
    assert net.name == v["network"], "bank X/Y mapping disagrees with the vector's file name"
    return net


def test_vectors_cover_what_readme_says(vectors):
    assert len(vectors) == 22
    assert len({v["network"] for v in vectors}) == 11


def test_vectors_normalized_inputs(bank, vectors):
    for i, v in enumerate(vectors):
        got = _case_net(bank, v).normalize_inputs(np.array(v["input_raw"]))
        np.testing.assert_allclose(got, v["input_normalized"], rtol=0, atol=TOL, err_msg=f"case {i}")


def test_vectors_normalized_outputs(bank, vectors):
    for i, v in enumerate(vectors):
        net = _case_net(bank, v)
        got = net.evaluate_normalized_output(np.array(v["input_raw"]))
        np.testing.assert_allclose(got, v["output_normalized"], rtol=0, atol=TOL, err_msg=f"case {i}")
        # the forward pass alone, on the reference's normalized inputs
        got2 = net.forward_normalized(np.array(v["input_normalized"]))
        np.testing.assert_allclose(got2, v["output_normalized"], rtol=0, atol=TOL, err_msg=f"case {i}")


def test_vectors_scores_and_advisory(bank, vectors):
    for i, v in enumerate(vectors):
        net = _case_net(bank, v)
        x = np.array(v["input_raw"])
        np.testing.assert_allclose(net.evaluate(x), v["output_scores"], rtol=0, atol=TOL, err_msg=f"case {i}")
        assert net.advise(x) == v["advisory_index"], f"case {i}: {v.get('note')}"
        assert ADVISORIES[v["advisory_index"]] == v["advisory"]


def test_batch_matches_single(bank, vectors):
    cases = [v for v in vectors if v["network"] == NET_1_1]
    net = bank.get(0, 0)
    xs = np.array([v["input_raw"] for v in cases])
    batch = net.evaluate(xs)
    assert batch.shape == (len(cases), 5)
    for row, x in zip(batch, xs):
        np.testing.assert_allclose(row, net.evaluate(x), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(net.advise(xs), [v["advisory_index"] for v in cases])


def test_evaluate_rejects_bad_inputs(bank):
    net = bank.get(0, 0)
    with pytest.raises(ValueError):
        net.evaluate(np.zeros(4))
    with pytest.raises(ValueError):
        net.evaluate(np.zeros((3, 6)))
    with pytest.raises(ValueError):
        net.evaluate([1000.0, float("nan"), 0.0, 500.0, 500.0])


def test_property5_region_gives_strong_right(bank):
    """Reluplex property 5 (README "Inputs"): intruder near, approaching from the left -> SR on N_1_1.

    Region: rho in [250, 400] ft, theta in [0.2, 0.4], psi in [-3.141592, -3.141592 + 0.005],
    v_own in [100, 400], v_int in [0, 400]. Checked on a grid and on its mirror (intruder on the
    right -> SL).
    """
    net = bank.get(0, 0)
    grid = [
        np.linspace(250.0, 400.0, 4),
        np.linspace(0.2, 0.4, 5),
        np.linspace(-3.141592, -3.141592 + 0.005, 3),
        np.linspace(100.0, 400.0, 4),
        np.linspace(0.0, 400.0, 5),
    ]
    xs = np.array(list(itertools.product(*grid)))
    assert np.all(net.advise(xs) == SR)
    mirror = xs.copy()
    mirror[:, 1:3] *= -1.0
    assert np.all(net.advise(mirror) == SL)


# --------------------------------------------------------------------------------------------
# All 45 files, constants, bank
# --------------------------------------------------------------------------------------------


def test_load_all_45(acas_dir):
    bank = NetworkBank(acas_dir)  # fresh: really loads and verifies SHA256SUMS
    nets = bank.load_all()
    assert len(nets) == 45 and len({n.name for n in nets}) == 45
    for n in nets:
        assert n.layer_sizes == (5, 50, 50, 50, 50, 50, 50, 5)
        # README: lines 5-8 are the same in all 45 files
        np.testing.assert_array_equal(n.input_min, [0.0, -3.141593, -3.141593, 100.0, 0.0])
        np.testing.assert_array_equal(n.input_max, [60760.0, 3.141593, 3.141593, 1200.0, 1200.0])
        np.testing.assert_allclose(n.means, [19791.091, 0, 0, 650, 600, 7.5188840201005975])
        np.testing.assert_allclose(n.ranges, [60261, 2 * math.pi, 2 * math.pi, 1100, 1200, 373.94992])
        assert not n.weights[0].flags.writeable
    assert bank.get(4, 8) is nets[-1]  # cached


def test_constants_and_file_names():
    assert ADVISORIES == ("COC", "WL", "WR", "SL", "SR")
    assert TURN_RATES_DEG == (0.0, 1.5, -1.5, 3.0, -3.0)
    assert TAUS_S == (0, 1, 5, 10, 20, 40, 60, 80, 100)
    assert network_filename(0, 0) == NET_1_1
    assert network_filename(4, 8) == "ACASXU_run2a_5_9_batch_2000.nnet"
    assert network_filename(ADVISORIES.index("WL"), 8) == "ACASXU_run2a_2_9_batch_2000.nnet"
    for bad in [(5, 0), (-1, 0), (0, 9)]:
        with pytest.raises(ValueError):
            network_filename(*bad)


def test_banks_share_a_parsed_network_until_its_bytes_change(tmp_path, acas_dir):
    """Each run builds its own bank; a network file is parsed once per process, not once per run
    (the cache is keyed by the file and the SHA-256 of its bytes)."""
    data = (acas_dir / NET_1_1).read_bytes()
    (tmp_path / NET_1_1).write_bytes(data)
    first = NetworkBank(tmp_path, verify=False).get(0, 0)
    assert NetworkBank(tmp_path, verify=False).get(0, 0) is first
    assert not first.weights[0].flags.writeable  # shared: it must be read-only
    # the same file with other bytes (the last weight line's first value changed) is parsed again
    lines = data.decode().splitlines(keepends=True)
    last = lines[-1]
    head, rest = last.split(",", 1)
    lines[-1] = repr(float(head) + 1.0) + "," + rest
    (tmp_path / NET_1_1).write_text("".join(lines))
    changed = NetworkBank(tmp_path, verify=False).get(0, 0)
    assert changed is not first
    assert changed.biases[-1][-1] == pytest.approx(first.biases[-1][-1] + 1.0)  # the last line: the last bias


def test_bank_missing_file_names_it(tmp_path):
    bank = NetworkBank(tmp_path)
    with pytest.raises(FileNotFoundError, match="ACASXU_run2a_3_2_batch_2000.nnet"):
        bank.get(2, 1)


def test_bank_checksum(tmp_path, acas_dir):
    data = (acas_dir / NET_1_1).read_bytes()
    (tmp_path / NET_1_1).write_bytes(data)
    good = hashlib.sha256(data).hexdigest()
    (tmp_path / "SHA256SUMS").write_text(f"{good}  {NET_1_1}\n")
    assert NetworkBank(tmp_path).get(0, 0).name == NET_1_1

    (tmp_path / "SHA256SUMS").write_text(f"{'0' * 64}  {NET_1_1}\n")
    with pytest.raises(NNetFormatError, match=NET_1_1):
        NetworkBank(tmp_path).get(0, 0)
    assert NetworkBank(tmp_path, verify=False).get(0, 0).name == NET_1_1

    (tmp_path / "SHA256SUMS").write_text(f"{good}  some_other_file.nnet\n")
    with pytest.raises(NNetFormatError, match=NET_1_1):
        NetworkBank(tmp_path).get(0, 0)


# --------------------------------------------------------------------------------------------
# Malformed files
# --------------------------------------------------------------------------------------------

# Line numbers in the real files: 1-3 comments, 4 header counts, 5 layer sizes, 6 symmetric,
# 7 min, 8 max, 9 means, 10 ranges, 11.. layer 1 weight rows (50 rows of 5), then 50 biases, ...


def _replace_line(lines, lineno, text):
    out = list(lines)
    out[lineno - 1] = text + "\n"
    return "".join(out)


def _first_token_to(lines, lineno, token):
    vals = lines[lineno - 1].split(",")
    vals[0] = token
    return _replace_line(lines, lineno, ",".join(vals).rstrip("\n"))


MALFORMED = {
    "empty": (lambda L: "", None),
    "only_comments": (lambda L: "".join(L[:3]), None),
    "truncated_half": (lambda L: "".join(L[: len(L) // 2]), None),
    "truncated_last_bias": (lambda L: "".join(L[:-1]), None),
    "truncated_mid_line": (lambda L: "".join(L[:20]) + L[20][:17], "line 21"),
    "nan_weight": (lambda L: _first_token_to(L, 11, "nan"), "line 11"),
    "inf_layer3_bias": (lambda L: _first_token_to(L, 300, "-inf"), "line 300"),
    "nan_bias": (lambda L: _first_token_to(L, 61, "NaN"), "line 61"),
    "non_numeric": (lambda L: _first_token_to(L, 40, "abc"), "line 40"),
    "non_numeric_header": (lambda L: _replace_line(L, 4, "7,five,5,50,"), "line 4"),
    "wrong_layer_count": (lambda L: _replace_line(L, 4, "6,5,5,50,"), "line 5"),
    "wrong_number_of_sizes": (lambda L: _replace_line(L, 5, "5,50,50,50,50,50,5,"), "line 5"),
    "sizes_disagree_with_inputs": (lambda L: _replace_line(L, 4, "7,6,5,50,"), "line 5"),
    "wrong_max_layer": (lambda L: _replace_line(L, 4, "7,5,5,60,"), "line 5"),
    "short_min_line": (lambda L: _replace_line(L, 7, "0.0,-3.141593,-3.141593,100.0,"), "line 7"),
    "zero_range": (lambda L: _replace_line(L, 10, "60261.0,0.0,6.28318530718,1100.0,1200.0,373.94992,"), "line 10"),
    "short_weight_row": (lambda L: _replace_line(L, 12, L[11].rstrip("\n").rsplit(",", 2)[0] + ","), "line 12"),
    "missing_row": (lambda L: "".join(L[:30] + L[31:]), None),
    "extra_garbage": (lambda L: "".join(L) + "garbage\n", f"line {620 + 1}"),
    "extra_numbers": (lambda L: "".join(L) + "1.0,\n", f"line {620 + 1}"),
    "binary_junk": (lambda L: "".join(L[:10]) + "\x00\xff\n", None),
}


@pytest.mark.parametrize("kind", sorted(MALFORMED))
def test_malformed_file_raises_naming_file(tmp_path, real_lines, kind):
    make, where = MALFORMED[kind]
    assert len(real_lines) == 620
    path = tmp_path / f"broken_{kind}.nnet"
    path.write_bytes(make(real_lines).encode("latin-1"))
    with pytest.raises(NNetFormatError) as exc:
        load_nnet(path)
    msg = str(exc.value)
    assert path.name in msg
    if where is not None:
        assert where in msg, msg


def test_unmodified_copy_loads(tmp_path, real_lines, bank):
    path = tmp_path / "copy.nnet"
    path.write_text("".join(real_lines))
    net = load_nnet(path)
    x = np.array([325.0, 0.3, -3.139, 250.0, 200.0])
    np.testing.assert_array_equal(net.evaluate(x), bank.get(0, 0).evaluate(x))


# --------------------------------------------------------------------------------------------
# Folder setting
# --------------------------------------------------------------------------------------------


def test_missing_folder_raises(tmp_path, monkeypatch):
    missing = tmp_path / "no_such_acasxu_folder"
    with pytest.raises(FileNotFoundError, match="no_such_acasxu_folder") as exc:
        network_dir(str(missing))
    assert "ReluplexCav2017" in str(exc.value)

    monkeypatch.setenv(ENV_VAR, str(missing))
    with pytest.raises(FileNotFoundError, match="no_such_acasxu_folder"):
        network_dir()


def test_folder_lacking_files_raises(tmp_path):
    (tmp_path / NET_1_1).write_text("x")
    with pytest.raises(FileNotFoundError, match="lacks 44 of the 45"):
        network_dir(tmp_path)


def test_folder_precedence(tmp_path, monkeypatch, acas_dir):
    monkeypatch.setenv(ENV_VAR, str(tmp_path / "elsewhere"))
    assert network_dir(str(acas_dir)) == acas_dir.resolve()  # explicit value wins
    monkeypatch.setenv(ENV_VAR, str(acas_dir))
    assert network_dir() == acas_dir.resolve()
    monkeypatch.delenv(ENV_VAR)
    assert nnet_mod._default_dir().resolve() == (REPO_ROOT.parent / "shared" / "acasxu").resolve()


# --------------------------------------------------------------------------------------------
# Geometry
# --------------------------------------------------------------------------------------------

NORTH = math.pi / 2


def test_intruder_to_the_left_has_positive_theta():
    # own heading north; intruder due west = on the left
    x = acas_inputs((0.0, 0.0), NORTH, 50.0, (-1000.0, 0.0), (0.0, 50.0))
    assert x[1] == pytest.approx(math.pi / 2, abs=1e-12)
    # due east = on the right
    x = acas_inputs((0.0, 0.0), NORTH, 50.0, (1000.0, 0.0), (0.0, 50.0))
    assert x[1] == pytest.approx(-math.pi / 2, abs=1e-12)
    # dead ahead
    x = acas_inputs((10.0, 20.0), NORTH, 50.0, (10.0, 1020.0), (0.0, 50.0))
    assert x[1] == pytest.approx(0.0, abs=1e-12)


def test_psi_relative_heading():
    # own north, intruder flying south: head-on
    x = acas_inputs((0.0, 0.0), NORTH, 50.0, (0.0, 2000.0), (0.0, -60.0))
    assert abs(x[2]) == pytest.approx(math.pi, abs=1e-12)
    # intruder flying west = rotated +90 deg (CCW) from north
    x = acas_inputs((0.0, 0.0), NORTH, 50.0, (0.0, 2000.0), (-60.0, 0.0))
    assert x[2] == pytest.approx(math.pi / 2, abs=1e-12)
    # same heading
    x = acas_inputs((0.0, 0.0), 0.3, 50.0, (500.0, 0.0), (60 * math.cos(0.3), 60 * math.sin(0.3)))
    assert x[2] == pytest.approx(0.0, abs=1e-12)


def test_units_and_wrapping():
    assert M_PER_FT == 0.3048 and FT_PER_M == pytest.approx(1 / 0.3048)
    x = acas_inputs((100.0, -50.0), 0.0, 0.3048 * 500, (100.0 + 304.8, -50.0), (0.0, 0.3048 * 700))
    assert x[0] == pytest.approx(1000.0, rel=1e-12)
    assert x[3] == pytest.approx(500.0, rel=1e-12)
    assert x[4] == pytest.approx(700.0, rel=1e-12)
    # headings wrap: own sigma = 3 pi (== pi), intruder behind-right etc. all land in [-pi, pi]
    for sigma in (3 * math.pi, -7.0, 12.0):
        x = acas_inputs((0.0, 0.0), sigma, 50.0, (-300.0, 250.0), (20.0, -40.0))
        assert -math.pi <= x[1] <= math.pi and -math.pi <= x[2] <= math.pi
        ref = acas_inputs((0.0, 0.0), wrap_pi(sigma), 50.0, (-300.0, 250.0), (20.0, -40.0))
        np.testing.assert_allclose(x, ref, atol=1e-9)
    with pytest.raises(ValueError):
        acas_inputs((0.0, 0.0), 0.0, -1.0, (1.0, 0.0), (0.0, 0.0))
    with pytest.raises(ValueError):
        acas_inputs((0.0, float("nan")), 0.0, 1.0, (1.0, 0.0), (0.0, 0.0))


def test_geometry_to_advisory_end_to_end(bank):
    """A left-side near head-on encounter built in ENU metres gives strong right on N_1_1."""
    rho_ft, theta, psi, v_own_ft, v_int_ft = 325.0, 0.3, -3.139092653589793, 250.0, 200.0
    sigma = 1.0  # any ownship heading
    own = np.array([1234.0, -567.0])
    intr = own + rho_ft * M_PER_FT * np.array([math.cos(sigma + theta), math.sin(sigma + theta)])
    v_int = v_int_ft * M_PER_FT * np.array([math.cos(sigma + psi), math.sin(sigma + psi)])
    x = acas_inputs(own, sigma, v_own_ft * M_PER_FT, intr, v_int)
    np.testing.assert_allclose(x, [rho_ft, theta, psi, v_own_ft, v_int_ft], atol=1e-9)
    assert ADVISORIES[bank.get(0, 0).advise(x)] == "SR"
    # mirror image: intruder on the right -> strong left
    intr_m = own + rho_ft * M_PER_FT * np.array([math.cos(sigma - theta), math.sin(sigma - theta)])
    v_int_m = v_int_ft * M_PER_FT * np.array([math.cos(sigma - psi), math.sin(sigma - psi)])
    xm = acas_inputs(own, sigma, v_own_ft * M_PER_FT, intr_m, v_int_m)
    assert xm[1] == pytest.approx(-theta) and ADVISORIES[bank.get(0, 0).advise(xm)] == "SL"
