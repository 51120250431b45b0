"""A run's credentials and the Zenoh settings that enforce them: mTLS plus access control.

Zenoh's own mechanisms (zenoh 1.x), nothing home-made:
- **Transport**: TLS with mutual authentication (mTLS). The world (the router) and every agent hold
  a certificate signed by the run's CA; a process without one cannot open a link at all.
- **Identity**: the certificate's common name, ``world``, ``aircraft-N`` or ``sitl-N`` (the
  ``daa-sitl --world`` process that is the truth of aircraft N: it may publish only that aircraft's
  SITL state and token, and receive only its SITL config and steps and the run's control).
- **Access control** on the router (``access_control``, default deny): aircraft N may publish only
  its own intent and command and its own liveliness token, and may receive only its own percept
  (state and observations) and config, the others' intents, and the run's tick, control and event
  messages (an agent the world refuses, as a second one for its aircraft, learns it there). Only the world publishes configs, percepts, ticks and control messages (it is the router: its own messages
  are not subject to the rules; every other session's are).

``make_credentials(DIR, ids)`` writes ``ca.pem`` (and ``ca.key``, keep it safe), ``world.pem`` /
``world.key``, and ``aircraft-N.pem`` / ``aircraft-N.key`` for each id. ``secure_config(DIR, role)``
returns the Zenoh configuration fragment of one role. Keys are ECDSA P-256; certificates last
``VALID_DAYS``.
"""
from __future__ import annotations

import datetime as _dt
import ipaddress
import os
from pathlib import Path

from . import keys
from .keys import ROOT
from .messages import AC_ID_MAX

VALID_DAYS = 30  # a run's credentials are short-lived: make new ones per campaign
WORLD = "world"
CA = "ca"
DEFAULT_HOSTS = ("localhost", "127.0.0.1")  # names the world's certificate is valid for


class CredentialsError(ValueError):
    """Missing or unusable credentials; the message names the file."""


def sitl_name(ac_id: int) -> str:
    """The identity of aircraft ``ac_id``'s ``daa-sitl --world`` process."""
    return "sitl-" + aircraft_name(ac_id).split("-", 1)[1]


def aircraft_name(ac_id: int) -> str:
    if isinstance(ac_id, bool) or not isinstance(ac_id, int) or not 0 <= ac_id <= AC_ID_MAX:
        raise ValueError(f"aircraft id must be an int in 0..{AC_ID_MAX}, got {ac_id!r}")
    return f"aircraft-{ac_id}"


def _write(path: Path, data: bytes, private: bool) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600 if private else 0o644)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def make_credentials(folder: str | os.PathLike, aircraft_ids, world_hosts=DEFAULT_HOSTS, sitl_ids=()) -> list[Path]:
    """A CA and one key pair + certificate for the world and for each aircraft, in ``folder``, and
    one for the ``daa-sitl`` process of each of ``sitl_ids``. ``world_hosts``: the DNS names and IP
    addresses agents use to reach the world (its certificate is checked against them). Returns the
    files written."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    now = _dt.datetime.now(_dt.timezone.utc)
    until = now + _dt.timedelta(days=VALID_DAYS)

    def name(cn: str):
        return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])

    def key_pem(key) -> bytes:
        return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                 serialization.NoEncryption())

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_cert = (x509.CertificateBuilder().subject_name(name("daa run CA")).issuer_name(name("daa run CA"))
               .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
               .not_valid_before(now).not_valid_after(until)
               .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
               .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                            content_commitment=False, key_encipherment=False,
                                            data_encipherment=False, key_agreement=False,
                                            encipher_only=False, decipher_only=False), critical=True)
               .sign(ca_key, hashes.SHA256()))
    written = []
    for fname, data, private in ((f"{CA}.pem", ca_cert.public_bytes(serialization.Encoding.PEM), False),
                                 (f"{CA}.key", key_pem(ca_key), True)):
        _write(folder / fname, data, private)
        written.append(folder / fname)

    sans = []
    for h in world_hosts:
        try:
            sans.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            sans.append(x509.DNSName(h))
    ids = sorted({int(i) for i in aircraft_ids})
    sitl = sorted({int(i) for i in sitl_ids})
    for cn, alt in [(WORLD, sans)] + [(n, [x509.DNSName(n)]) for n in
                                      [aircraft_name(i) for i in ids] + [sitl_name(i) for i in sitl]]:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (x509.CertificateBuilder().subject_name(name(cn)).issuer_name(ca_cert.subject)
                .public_key(key.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(now).not_valid_after(until)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(x509.SubjectAlternativeName(alt), critical=False)
                .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                      ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
                .sign(ca_key, hashes.SHA256()))
        for fname, data, private in ((f"{cn}.pem", cert.public_bytes(serialization.Encoding.PEM), False),
                                     (f"{cn}.key", key_pem(key), True)):
            _write(folder / fname, data, private)
            written.append(folder / fname)
    return written + write_mavlink_keys(folder, ids)


MAVLINK_KEY_BYTES = 32  # MAVLink 2 signing: a 32-byte secret shared by the agent and its autopilot


def mavlink_key_name(ac_id: int) -> str:
    return f"mavlink-{ac_id}.key"


def write_mavlink_keys(folder: str | os.PathLike, aircraft_ids) -> list[Path]:
    """One MAVLink 2 signing secret per aircraft (hex, private): its agent and its autopilot share it."""
    folder = Path(folder)
    out = []
    for i in sorted({int(i) for i in aircraft_ids}):
        aircraft_name(i)  # the id check
        p = folder / mavlink_key_name(i)
        _write(p, os.urandom(MAVLINK_KEY_BYTES).hex().encode() + b"\n", True)
        out.append(p)
    return out


def read_mavlink_key(path: str | os.PathLike) -> bytes:
    """The 32-byte signing secret in ``path`` (64 hex digits); CredentialsError naming what is wrong."""
    p = Path(path)
    try:
        text = p.read_text().strip()
    except OSError as err:
        raise CredentialsError(f"cannot read the MAVLink key {p}: {err.strerror or err}") from None
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) != MAVLINK_KEY_BYTES:
        raise CredentialsError(f"{p} is not a MAVLink signing key ({2 * MAVLINK_KEY_BYTES} hex digits; "
                               "`daa keys` writes them)")
    return key


def aircraft_in(folder: str | os.PathLike) -> list[int]:
    """The aircraft whose certificate (``aircraft-N.pem``) is in ``folder``, sorted."""
    import re

    folder = Path(folder)
    if not folder.is_dir():
        raise CredentialsError(f"credentials folder {folder} does not exist (make it with `daa keys {folder}`)")
    ids = []
    for p in folder.glob("aircraft-*.pem"):
        m = re.fullmatch(r"aircraft-(0|[1-9]\d{0,4})\.pem", p.name)
        if m and int(m.group(1)) <= AC_ID_MAX:
            ids.append(int(m.group(1)))
    return sorted(ids)


def _need(folder: Path, *names: str) -> list[str]:
    out = []
    for n in names:
        p = folder / n
        if not p.is_file():
            raise CredentialsError(f"missing credential file {p} (make them with `daa keys {folder}`)")
        out.append(str(p.resolve()))
    return out


def _sitl_rules(i: int, any_run: str) -> list[dict]:
    """What aircraft ``i``'s ``daa-sitl --world`` process may do: report its truth, follow the
    world's steps and control, see the world; nothing of any agent's."""
    me, rid = f"{any_run}/sitl/{i}", sitl_name(i)
    return [
        {"id": f"{rid} sends", "permission": "allow", "flows": ["ingress"], "messages": ["put"],
         "key_exprs": [f"{me}/state"]},
        {"id": f"{rid} token", "permission": "allow", "flows": ["ingress"], "messages": ["liveliness_token"],
         "key_exprs": [f"{me}/alive"]},
        {"id": f"{rid} subscribes", "permission": "allow", "flows": ["ingress"], "messages": ["declare_subscriber"],
         "key_exprs": [f"{me}/config", f"{me}/step", f"{any_run}/control"]},
        {"id": f"{rid} watches", "permission": "allow", "flows": ["ingress"],
         "messages": ["declare_liveliness_subscriber", "liveliness_query"], "key_exprs": [f"{any_run}/world/alive"]},
        {"id": f"{rid} learns its readers", "permission": "allow", "flows": ["egress"],
         "messages": ["declare_subscriber"], "key_exprs": [f"{me}/state"]},
        {"id": f"{rid} receives", "permission": "allow", "flows": ["egress"], "messages": ["put"],
         "key_exprs": [f"{me}/config", f"{me}/step", f"{any_run}/control"]},
        {"id": f"{rid} sees the world", "permission": "allow", "flows": ["egress"], "messages": ["liveliness_token"],
         "key_exprs": [f"{any_run}/world/alive"]},
    ]


def acl_rules(aircraft_ids, sitl_ids=()) -> dict:
    """The router's ``access_control`` section: default deny; per aircraft, its own keys only, and
    per ``daa-sitl`` process of ``sitl_ids``, its aircraft's SITL keys only."""
    any_run = f"{ROOT}/*"
    rules, subjects, policies = [], [], []
    for i in sorted({int(x) for x in aircraft_ids}):
        me = f"{any_run}/ac/{i}"
        cn = aircraft_name(i)
        rid = f"{cn}"
        puts = [f"{me}/{leaf}" for leaf in keys.AGENT_PUTS]
        reads = ([f"{me}/{leaf}" for leaf in keys.AGENT_READS_OWN] + [f"{any_run}/ac/*/{leaf}" for leaf in
                 keys.AGENT_READS_EVERY_AC] + [f"{any_run}/{leaf}" for leaf in keys.AGENT_READS_RUN])
        watches = [f"{any_run}/{leaf}" for leaf in keys.AGENT_WATCHES]
        rules += [
            {"id": f"{rid} sends", "permission": "allow", "flows": ["ingress"], "messages": ["put"], "key_exprs": puts},
            {"id": f"{rid} token", "permission": "allow", "flows": ["ingress"],
             "messages": ["liveliness_token"], "key_exprs": [f"{me}/{leaf}" for leaf in keys.AGENT_TOKENS]},
            {"id": f"{rid} subscribes", "permission": "allow", "flows": ["ingress"],
             "messages": ["declare_subscriber"], "key_exprs": reads},
            {"id": f"{rid} watches", "permission": "allow", "flows": ["ingress"],
             "messages": ["declare_liveliness_subscriber", "liveliness_query"], "key_exprs": watches},
            # a client publishes only where it knows of a subscriber, so it must learn of the ones on
            # what it sends; they are declared on wildcards (the world's ac/*/cmd), so the rule is one
            {"id": f"{rid} learns its readers", "permission": "allow", "flows": ["egress"],
             "messages": ["declare_subscriber"], "key_exprs": [f"{any_run}/ac/*/{leaf}" for leaf in keys.AGENT_PUTS]},
            {"id": f"{rid} receives", "permission": "allow", "flows": ["egress"], "messages": ["put"],
             "key_exprs": reads},
            {"id": f"{rid} sees who is there", "permission": "allow", "flows": ["egress"],
             "messages": ["liveliness_token"], "key_exprs": watches},
        ]
        subjects.append({"id": cn, "cert_common_names": [cn]})
        policies.append({"id": f"{cn} policy", "subjects": [cn],
                         "rules": [r["id"] for r in rules if r["id"].startswith(rid + " ")]})
    for i in sorted({int(x) for x in sitl_ids}):
        cn = sitl_name(i)
        mine = _sitl_rules(i, any_run)
        rules += mine
        subjects.append({"id": cn, "cert_common_names": [cn]})
        policies.append({"id": f"{cn} policy", "subjects": [cn], "rules": [r["id"] for r in mine]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def secure_config(folder: str | os.PathLike, role: str, aircraft_ids=(), sitl_ids=()) -> dict:
    """The Zenoh settings of ``role`` (``"world"``, ``aircraft-N`` or ``sitl-N``) from the credentials
    in ``folder``: mTLS with the run's CA, and on the world the access-control rules of
    ``aircraft_ids`` and of the ``daa-sitl`` processes of ``sitl_ids``."""
    folder = Path(folder)
    ca, = _need(folder, f"{CA}.pem")
    cert, key = _need(folder, f"{role}.pem", f"{role}.key")
    tls = {"root_ca_certificate": ca, "enable_mtls": True, "verify_name_on_connect": True,
           "listen_certificate": cert, "listen_private_key": key,
           "connect_certificate": cert, "connect_private_key": key}
    out: dict = {"transport": {"link": {"tls": tls}}}
    if role == WORLD:
        out["access_control"] = acl_rules(aircraft_ids, sitl_ids)
    return out


def is_loopback(endpoint: str) -> bool:
    """True for an endpoint such as ``tcp/127.0.0.1:7447`` or ``tls/localhost:7447``."""
    try:
        host = endpoint.split("/", 1)[1].rsplit(":", 1)[0].strip("[]")
    except IndexError:
        return False
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


# -- why a secure connection failed ---------------------------------------------------------------
def certificate_problem(folder: str | os.PathLike, role: str, now: _dt.datetime | None = None) -> str | None:
    """What is wrong with ``role``'s own certificate in ``folder`` before any connection is tried:
    not yet valid, expired, or made for another name (an aircraft-1 certificate renamed aircraft-2
    cannot have aircraft 2's keys: the world's access control admits it by its name). None if fine."""
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    path = Path(folder) / f"{role}.pem"
    try:
        cert = x509.load_pem_x509_certificate(path.read_bytes())
    except (OSError, ValueError) as err:
        return f"{path}: not a readable certificate ({err})"
    now = now or _dt.datetime.now(_dt.timezone.utc)
    names = [a.value for a in cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)]
    if names != [role]:
        return (f"{path} is the certificate of {', '.join(map(str, names)) or 'no name'}, not of {role}: the world "
                f"admits a certificate on its own aircraft's keys only")
    if now < cert.not_valid_before_utc:
        return f"{path} is not valid yet (from {cert.not_valid_before_utc:%Y-%m-%d %H:%M} UTC): check this host's clock"
    if now > cert.not_valid_after_utc:
        return f"{path} expired on {cert.not_valid_after_utc:%Y-%m-%d %H:%M} UTC: make new credentials (`daa keys`)"
    return None


def tls_refusal(endpoint: str, folder: str | os.PathLike, role: str, timeout_s: float = 5.0) -> str | None:
    """Why a TLS handshake with the world at ``endpoint`` (``tls/HOST:PORT``) fails for ``role``'s
    credentials, in words (its certificate expired, another CA, the world's name, the world refused
    ours), by trying one with Python's ssl; None if it succeeds or the endpoint is not tls/."""
    import socket
    import ssl

    if not endpoint.startswith("tls/"):
        return None
    host, _, port = endpoint[4:].rpartition(":")
    host = host.strip("[]")
    folder = Path(folder)
    try:
        ctx = ssl.create_default_context(ssl.Purpose.SERVER_AUTH, cafile=str(folder / f"{CA}.pem"))
        ctx.load_cert_chain(str(folder / f"{role}.pem"), str(folder / f"{role}.key"))
    except (OSError, ssl.SSLError) as err:
        return f"the credentials in {folder} cannot be used: {err}"
    try:
        with socket.create_connection((host, int(port)), timeout=timeout_s) as raw:
            with ctx.wrap_socket(raw, server_hostname=host) as tls:
                tls.settimeout(timeout_s)
                try:  # TLS 1.3: the world's verdict on our certificate comes after the handshake
                    tls.recv(1)
                except (TimeoutError, socket.timeout):
                    return None
                except ssl.SSLError as err:
                    return _alert(err)
                return None
    except ssl.SSLCertVerificationError as err:
        return f"the world's certificate at {endpoint} is refused: {err.verify_message} (is it of this run's CA, " \
               f"for the name {host!r}?)"
    except ssl.SSLError as err:
        return _alert(err)
    except ConnectionRefusedError:
        return f"nothing listens at {endpoint}"
    except (OSError, ValueError) as err:
        return f"cannot reach {endpoint}: {err}"


def _alert(err) -> str:
    reason = getattr(err, "reason", None) or str(err)
    words = {"UNKNOWN_CA": "it does not know our CA (credentials of another run)",
             "BAD_CERTIFICATE": "it refused our certificate", "CERTIFICATE_EXPIRED": "our certificate has expired",
             "CERTIFICATE_REQUIRED": "it wants a certificate", "DECRYPT_ERROR": "our key does not match"}
    said = next((w for k, w in words.items() if k in str(reason).upper()), str(reason))
    return f"the world refused the TLS handshake: {said} ({reason})"


# -- rate limits ------------------------------------------------------------------------------------
# Puts a second an agent's link may make on each of its keys (intent, cmd, events), at the world's
# router: Zenoh's downsampling, kept per link and key, drops the excess, so a flood from one client
# costs the others nothing. Twice the fastest lock-step tick measured (0.9 ms with 2 route followers,
# benchmarks/results/distributed.json (the measurement formerly distributed_s13.json)): a real agent puts one of each a tick, never faster (ours).
AGENT_MAX_PUT_HZ = 2000.0


def rate_limits() -> list[dict]:
    """The world router's ``downsampling`` section: every agent key an agent puts on, at most
    ``AGENT_MAX_PUT_HZ`` per link and key (both modes: without --secure too)."""
    return [{"id": "agent puts", "messages": ["put"], "flows": ["ingress"],
             "rules": [{"key_expr": f"{ROOT}/*/ac/*/{leaf}", "freq": AGENT_MAX_PUT_HZ} for leaf in keys.AGENT_PUTS]}]
