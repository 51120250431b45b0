"""A secure connection that fails says why (issue 27): its own certificate expired, not yet valid or
of another aircraft (said before connecting, exit code 2), the world's certificate of another CA, the
world refusing ours, nothing listening; never a bare "Timeout!"."""
from __future__ import annotations

import datetime as dt
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from bus_schemas.security import certificate_problem, make_credentials, secure_config, tls_refusal
from bus_schemas.zenoh_bus import ZenohBus
from tests.dist_util import free_port

pytestmark = pytest.mark.slow  # the quick tier (-m "not slow") leaves these out: docs/contributing.md

BIN = Path(sys.executable).parent


def _reissue(folder: Path, role: str, before: dt.datetime, after: dt.datetime) -> None:
    """``role``'s certificate signed again by the folder's CA with another validity period."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization

    ca_key = serialization.load_pem_private_key((folder / "ca.key").read_bytes(), None)
    ca = x509.load_pem_x509_certificate((folder / "ca.pem").read_bytes())
    old = x509.load_pem_x509_certificate((folder / f"{role}.pem").read_bytes())
    b = (x509.CertificateBuilder().subject_name(old.subject).issuer_name(ca.subject).public_key(old.public_key())
         .serial_number(x509.random_serial_number()).not_valid_before(before).not_valid_after(after))
    for ext in old.extensions:
        b = b.add_extension(ext.value, ext.critical)
    (folder / f"{role}.pem").write_bytes(b.sign(ca_key, hashes.SHA256()).public_bytes(serialization.Encoding.PEM))


@pytest.fixture(scope="module")
def run_creds(tmp_path_factory):
    d = tmp_path_factory.mktemp("run")
    make_credentials(d, [1, 2])
    return d


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def test_an_own_certificate_that_cannot_work_is_named_before_connecting(run_creds, tmp_path):
    assert certificate_problem(run_creds, "aircraft-2") is None
    now = dt.datetime.now(dt.timezone.utc)
    expired = _copy(run_creds, tmp_path / "expired")
    _reissue(expired, "aircraft-2", now - dt.timedelta(days=10), now - dt.timedelta(days=1))
    assert "expired on" in certificate_problem(expired, "aircraft-2")
    future = _copy(run_creds, tmp_path / "future")
    _reissue(future, "aircraft-2", now + dt.timedelta(days=1), now + dt.timedelta(days=10))
    assert "not valid yet" in certificate_problem(future, "aircraft-2")
    renamed = _copy(run_creds, tmp_path / "renamed")  # aircraft 1's certificate passed off as aircraft 2's
    for ext in ("pem", "key"):
        shutil.copy(renamed / f"aircraft-1.{ext}", renamed / f"aircraft-2.{ext}")
    assert "is the certificate of aircraft-1, not of aircraft-2" in certificate_problem(renamed, "aircraft-2")
    # daa-agent says so at once, exit code 2 (it used to loop on "no config yet" until the world ended)
    r = subprocess.run([str(BIN / "daa-agent"), "--id", "2", "--secure", str(renamed), "--connect",
                        f"tls/127.0.0.1:{free_port()}"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "not of aircraft-2" in r.stderr, r.stderr


def test_a_refused_handshake_says_why(run_creds, tmp_path):
    port = free_port()
    ep = f"tls/127.0.0.1:{port}"
    assert tls_refusal(ep, run_creds, "aircraft-2") == f"nothing listens at {ep}"
    world = ZenohBus(mode="router", listen=[ep], extra_config=secure_config(run_creds, "world", [1, 2]))
    try:
        assert tls_refusal(ep, run_creds, "aircraft-2") is None  # the run's own credentials: no refusal
        other = tmp_path / "other"
        make_credentials(other, [2])  # another run's CA
        why = tls_refusal(ep, other, "aircraft-2")
        assert why.startswith("the world's certificate at") and "refused" in why, why
        now = dt.datetime.now(dt.timezone.utc)
        expired = _copy(run_creds, tmp_path / "expired")
        _reissue(expired, "aircraft-2", now - dt.timedelta(days=10), now - dt.timedelta(days=1))
        why = tls_refusal(ep, expired, "aircraft-2")
        assert why is not None and why.startswith("the world refused the TLS handshake"), why
        # what daa-agent prints when its connection fails: the reason, not zenoh's "Timeout!"
        r = subprocess.run([str(BIN / "daa-agent"), "--id", "2", "--secure", str(other), "--connect", ep,
                            "--connect-timeout", "2"], capture_output=True, text=True, timeout=60)
        assert r.returncode == 1 and "the world's certificate at" in r.stderr, r.stderr
    finally:
        world.close()
