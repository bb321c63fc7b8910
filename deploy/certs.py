"""A fleet's certificates: one fleet CA, one certificate per identity (``cobra secure init``).

    cobra secure init --fleet demo --robots r0..r9 [--operators alice,bob] \
        [--hosts hostA,10.0.0.5] --out DIR

writes into ``DIR`` (every file mode 0600, the folder 0700):

* ``ca.crt`` / ``ca.key``: the fleet CA (an ECDSA P-256 key). Every link trusts only
  ``ca.crt``; ``ca.key`` signs new certificates and belongs on no robot.
* ``<identity>.crt`` / ``<identity>.key`` per identity, its common name (CN) the identity:
  each robot (``r0`` …), each operator, ``world``, ``monitor``, ``viewer``, and ``router``
  (whose certificate also names ``localhost``, ``127.0.0.1`` and ``--hosts`` so clients
  can check the name they connect to).
* ``fleet.json``: the fleet, its robots and operators (:class:`fleet.acl.Manifest`), from
  which the router builds its access control by CN (:func:`fleet.acl.access_control`).

Only the ``cryptography`` package does cryptography here; this module only chooses names,
validity and file modes.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
import re
from collections.abc import Iterable, Sequence
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from fleet.acl import CA, ROUTER_ID, Manifest, cert_path, key_path

VALID_DAYS = 825
"""Validity of every certificate (days); the CA's is the same."""


def expand_robots(spec: str) -> list[str]:
    """``r0..r9`` → ``r0`` … ``r9``; ``a,b,c`` → those; ``r0..r3,x`` mixed. ValueError for
    a range whose ends differ in more than the number."""
    out: list[str] = []
    for part in (p.strip() for p in spec.split(",")):
        if not part:
            continue
        if ".." in part:
            lo, _, hi = part.partition("..")
            a, b = re.fullmatch(r"(.*?)(\d+)", lo), re.fullmatch(r"(.*?)(\d+)", hi)
            if a is None or b is None or a.group(1) != b.group(1) or int(a[2]) > int(b[2]):
                raise ValueError(f"bad robot range {part!r}: write r0..r9")
            out += [f"{a[1]}{i}" for i in range(int(a[2]), int(b[2]) + 1)]
        else:
            out.append(part)
    return out


def _write(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` with mode 0600 (also when it existed with another)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.chmod(path, 0o600)


def _key() -> ec.EllipticCurvePrivateKey:
    return ec.generate_private_key(ec.SECP256R1())


def _pem_key(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )


def _name(cn: str, fleet: str) -> x509.Name:
    return x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, f"cobra fleet {fleet}"),
            x509.NameAttribute(NameOID.COMMON_NAME, cn),
        ]
    )


def make_ca(fleet: str, now: dt.datetime | None = None) -> tuple[x509.Certificate, bytes]:
    """A self-signed CA for ``fleet``: its certificate and its key (PEM)."""
    now = now or dt.datetime.now(dt.UTC)
    key = _key()
    name = _name(f"cobra {fleet} CA", fleet)
    cert = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=VALID_DAYS))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                key_cert_sign=True,
                crl_sign=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), False)
        .sign(key, hashes.SHA256())
    )
    return cert, _pem_key(key)


def _san(hosts: Iterable[str]) -> list[x509.GeneralName]:
    out: list[x509.GeneralName] = []
    for h in hosts:
        try:
            out.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            out.append(x509.DNSName(h))
    return out


def issue(
    ca_cert: x509.Certificate,
    ca_key_pem: bytes,
    cn: str,
    fleet: str,
    hosts: Sequence[str] = (),
    now: dt.datetime | None = None,
) -> tuple[bytes, bytes]:
    """A certificate for identity ``cn`` signed by the CA (PEM cert, PEM key), for both
    ends of a TLS link. ``hosts`` become its subject alternative names: only the router's
    has any, so only it passes the name check of a client (``verify_name_on_connect``)."""
    now = now or dt.datetime.now(dt.UTC)
    ca_key = serialization.load_pem_private_key(ca_key_pem, password=None)
    assert isinstance(ca_key, ec.EllipticCurvePrivateKey)
    key = _key()
    names = _san(hosts)  # only the router's certificate names hosts: no other can pose as it
    builder = (
        x509.CertificateBuilder()
        .subject_name(_name(cn, fleet))
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=VALID_DAYS))
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            x509.ExtendedKeyUsage(
                [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
            ),
            critical=False,
        )
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), False
        )
    )
    if names:
        builder = builder.add_extension(x509.SubjectAlternativeName(names), critical=False)
    cert = builder.sign(ca_key, hashes.SHA256())
    return cert.public_bytes(serialization.Encoding.PEM), _pem_key(key)


ROUTER_HOSTS = ("localhost", "127.0.0.1")
"""Names the router's certificate always carries (a fleet on one machine)."""


def init(
    out: Path,
    fleet: str,
    robots: Sequence[str],
    operators: Sequence[str] = ("operator",),
    hosts: Sequence[str] = (),
) -> Manifest:
    """Make the fleet CA and every identity's certificate in ``out`` (see the module
    docstring); ValueError for a bad or repeated name, FileExistsError if ``out`` already
    holds a CA (never overwrite a fleet's CA by accident)."""
    manifest = Manifest(fleet=fleet, robots=list(robots), operators=list(operators))
    if (out / CA).exists():
        raise FileExistsError(f"{out / CA} exists: a fleet CA is already there")
    out.mkdir(parents=True, exist_ok=True)
    os.chmod(out, 0o700)
    ca_cert, ca_key = make_ca(fleet)
    _write(out / CA, ca_cert.public_bytes(serialization.Encoding.PEM))
    _write(key_path(out, "ca"), ca_key)
    for ident in manifest.identities():
        extra = [*ROUTER_HOSTS, *hosts] if ident == ROUTER_ID else []
        cert, key = issue(ca_cert, ca_key, ident, fleet, extra)
        _write(cert_path(out, ident), cert)
        _write(key_path(out, ident), key)
    manifest.save(out)
    return manifest


def common_name(cert_pem: bytes) -> str:
    """The CN of a PEM certificate."""
    cert = x509.load_pem_x509_certificate(cert_pem)
    return str(cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value)


__all__ = [
    "ROUTER_HOSTS",
    "VALID_DAYS",
    "common_name",
    "expand_robots",
    "init",
    "issue",
    "make_ca",
]
