"""Generate the TLS material of a HAVEN deployment: a private CA, the router's certificate, client certificates.

    python deploy/make_certs.py --out deploy/secrets --router-host 127.0.0.1 --router-host localhost \
        --client learner --client hostb --client hostc

writes into ``--out``:

- ``ca.pem`` (give it to every host: clients verify the router with it, the router verifies clients) and
  ``ca-key.pem`` (keep it on the machine that issues certificates; nothing at run time needs it);
- ``router.pem`` / ``router-key.pem``: the router's certificate, valid for every ``--router-host`` (IP
  addresses become IP SANs, names DNS SANs; clients check the address they dial against these);
- ``<name>.pem`` / ``<name>-key.pem`` per ``--client``: a client certificate whose common name is ``<name>``
  (the router's access-control list can match it, see deploy/make_configs.py).

Keys are ECDSA P-256 in PKCS#8 PEM, written with mode 0600; every file is written atomically. An existing CA
in ``--out`` is reused (so new clients can be added later) unless ``--new-ca`` is given. Only the standard
library and the ``cryptography`` package are needed.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import ipaddress
import os
import re
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

DEFAULT_ROUTER_HOSTS = ("127.0.0.1", "localhost")
DEFAULT_DAYS = 825
"""Leaf lifetime: the longest that common TLS clients accept; the CA lives ten times as long."""

_NAME_RE = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.\-]{0,63}")
"""Client names become file names and certificate common names: keep them plain."""


@dataclasses.dataclass(frozen=True)
class CertPaths:
    """Where :func:`make_certs` wrote each file."""

    ca: Path
    ca_key: Path
    router: Path
    router_key: Path
    clients: dict[str, tuple[Path, Path]]
    """client name -> (certificate, private key)."""


def write_file_atomic(path: Path, data: bytes, mode: int) -> None:
    """Write ``data`` to a temp file in the same directory, chmod it, then rename it over ``path``."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _write_key(path: Path, key: ec.EllipticCurvePrivateKey) -> None:
    pem = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption())
    write_file_atomic(path, pem, 0o600)


def _write_cert(path: Path, cert: x509.Certificate) -> None:
    write_file_atomic(path, cert.public_bytes(serialization.Encoding.PEM), 0o644)


def _san(host: str) -> x509.GeneralName:
    try:
        return x509.IPAddress(ipaddress.ip_address(host))
    except ValueError:
        return x509.DNSName(host)


def _issue(
    subject_cn: str,
    key: ec.EllipticCurvePrivateKey,
    ca_cert: x509.Certificate,
    ca_key: ec.EllipticCurvePrivateKey,
    *,
    days: int,
    usages: Sequence[x509.ObjectIdentifier],
    sans: Sequence[x509.GeneralName] = (),
) -> x509.Certificate:
    now = datetime.datetime.now(datetime.timezone.utc)
    builder = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, subject_cn)]))
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))  # tolerate small clock skew between hosts
        .not_valid_after(now + datetime.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True, content_commitment=False, key_encipherment=False, data_encipherment=False,
                key_agreement=False, key_cert_sign=False, crl_sign=False, encipher_only=False, decipher_only=False,
            ),
            critical=True,
        )  # fmt: skip
        .add_extension(x509.ExtendedKeyUsage(list(usages)), critical=False)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False
        )
    )
    if sans:
        builder = builder.add_extension(x509.SubjectAlternativeName(list(sans)), critical=False)
    return builder.sign(ca_key, hashes.SHA256())


def _new_ca(days: int) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "HAVEN deployment CA")])
    now = datetime.datetime.now(datetime.timezone.utc)
    cert = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=False, content_commitment=False, key_encipherment=False, data_encipherment=False,
                key_agreement=False, key_cert_sign=True, crl_sign=True, encipher_only=False, decipher_only=False,
            ),
            critical=True,
        )  # fmt: skip
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .sign(key, hashes.SHA256())
    )
    return cert, key


def _load_ca(ca_path: Path, key_path: Path) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    cert = x509.load_pem_x509_certificate(ca_path.read_bytes())
    key = serialization.load_pem_private_key(key_path.read_bytes(), password=None)
    if not isinstance(key, ec.EllipticCurvePrivateKey) or key.public_key() != cert.public_key():
        raise ValueError(f"{key_path} is not the private key of {ca_path}")
    return cert, key


def validate_name(name: str) -> str:
    """Return ``name`` if it can be a client name (1-64 of ``[A-Za-z0-9_.-]``, no leading '.' or '-')."""
    if not isinstance(name, str) or not _NAME_RE.fullmatch(name) or name in ("ca", "router"):
        raise ValueError(
            f"client name {name!r} is not allowed: use 1 to 64 characters from [A-Za-z0-9_.-], not starting "
            "with '.' or '-', and not 'ca' or 'router'"
        )
    return name


def make_certs(
    out_dir: str | Path,
    clients: Sequence[str],
    router_hosts: Sequence[str] = DEFAULT_ROUTER_HOSTS,
    *,
    days: int = DEFAULT_DAYS,
    new_ca: bool = False,
) -> CertPaths:
    """Write (or reuse) the CA, then a fresh router certificate and one certificate per client, in ``out_dir``.

    The router certificate and client certificates are re-issued on every call (cheap; old ones stay valid
    until they expire, since they share the CA). Raises ValueError for a bad client name, no router host,
    duplicate clients, or a CA key that does not match the CA certificate.
    """
    if not router_hosts:
        raise ValueError("give at least one router host (the address clients dial, e.g. 127.0.0.1)")
    names = [validate_name(c) for c in clients]
    if len(set(names)) != len(names):
        raise ValueError(f"duplicate client names in {list(clients)}")
    if days <= 0:
        raise ValueError(f"days must be positive, got {days}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ca_path, ca_key_path = out / "ca.pem", out / "ca-key.pem"
    if ca_path.exists() and ca_key_path.exists() and not new_ca:
        ca_cert, ca_key = _load_ca(ca_path, ca_key_path)
    else:
        ca_cert, ca_key = _new_ca(days * 10)
        _write_key(ca_key_path, ca_key)
        _write_cert(ca_path, ca_cert)

    router_key = ec.generate_private_key(ec.SECP256R1())
    router_cert = _issue(
        "haven-router", router_key, ca_cert, ca_key, days=days,
        usages=[ExtendedKeyUsageOID.SERVER_AUTH], sans=[_san(h) for h in router_hosts],
    )  # fmt: skip
    paths = CertPaths(ca_path, ca_key_path, out / "router.pem", out / "router-key.pem", {})
    _write_key(paths.router_key, router_key)
    _write_cert(paths.router, router_cert)
    for name in names:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = _issue(name, key, ca_cert, ca_key, days=days, usages=[ExtendedKeyUsageOID.CLIENT_AUTH])
        cert_path, key_path = out / f"{name}.pem", out / f"{name}-key.pem"
        _write_key(key_path, key)
        _write_cert(cert_path, cert)
        paths.clients[name] = (cert_path, key_path)
    return paths


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", required=True, help="directory for the certificates and keys")
    parser.add_argument(
        "--router-host", action="append", default=None,
        help=f"an address clients use to reach the router (repeat); default {' and '.join(DEFAULT_ROUTER_HOSTS)}",
    )  # fmt: skip
    parser.add_argument("--client", action="append", default=[], help="a client certificate to issue (repeat)")
    parser.add_argument("--days", type=int, default=DEFAULT_DAYS, help="validity of the leaf certificates")
    parser.add_argument("--new-ca", action="store_true", help="replace an existing CA in --out")
    args = parser.parse_args(argv)
    try:
        hosts = args.router_host or DEFAULT_ROUTER_HOSTS
        paths = make_certs(args.out, args.client, hosts, days=args.days, new_ca=args.new_ca)
    except (ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"CA {paths.ca}; router {paths.router}; clients: {', '.join(paths.clients) or 'none'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
