"""Test certificates for the mesh's TLS endpoints: one CA, one router certificate, one client
certificate per mesh principal (``launcher``, ``world``, ``muav``, ``uav<id>``).

Made with the ``cryptography`` package (pinned in pyproject.toml) rather than the ``openssl``
command line, which slim images and fresh CI machines do not always have. Keys are ECDSA
P-256, certificates X.509 v3 signed SHA-256; the router certificate carries the router's
host names / IP addresses as subjectAltName (what a TLS client verifies), each client
certificate has the principal's name as common name (what zenoh's ACL subjects match with
``cert_common_names``). Private keys are written 0600.

These are TEST certificates (short-lived by default, CA key written next to them so that more
clients can be signed later): for aircraft, make the CA on an offline machine and give each
aircraft only its own key (docs/security.md).
"""

from __future__ import annotations

import datetime as _dt
import ipaddress
import os
from dataclasses import dataclass
from pathlib import Path

from companion.mesh.keys import principals

#: Default validity of test certificates (days).
DEFAULT_VALID_DAYS: int = 30
CA_NAME: str = "skyweave-test-ca"
ROUTER_NAME: str = "router"


@dataclass(frozen=True)
class CertPair:
    """A certificate and its private key (PEM files)."""

    cert: Path
    key: Path


@dataclass(frozen=True)
class CertSet:
    """Everything :func:`make_test_certs` wrote: ``ca`` (with its key), ``router``, and
    ``clients[name]`` for each principal."""

    ca: CertPair
    router: CertPair
    clients: dict[str, CertPair]


def _write_private(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.chmod(path, 0o600)


def _key_pem(key) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _new_key():
    from cryptography.hazmat.primitives.asymmetric import ec

    return ec.generate_private_key(ec.SECP256R1())


def _name(common_name: str):
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "Skyweave test"),
                      x509.NameAttribute(NameOID.COMMON_NAME, common_name)])


def _check_name(name: str) -> str:
    if not isinstance(name, str) or not name or len(name) > 64 or not all(c.isalnum() or c in "-_." for c in name):
        raise ValueError(f"certificate name must be 1-64 characters [A-Za-z0-9._-], got {name!r}")
    return name


def _san(hosts) -> list:
    from cryptography import x509

    out = []
    for h in hosts:
        try:
            out.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            out.append(x509.DNSName(str(h)))
    return out


def make_ca(out_dir: Path, name: str = CA_NAME, valid_days: int = DEFAULT_VALID_DAYS) -> CertPair:
    """A self-signed CA (``<out_dir>/ca.pem``, ``ca.key``)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization

    if not 1 <= int(valid_days) <= 3650:
        raise ValueError(f"valid_days {valid_days} outside [1, 3650]")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    key = _new_key()
    now = _dt.datetime.now(_dt.timezone.utc)
    subject = _name(_check_name(name))
    cert = (x509.CertificateBuilder().subject_name(subject).issuer_name(subject).public_key(key.public_key())
            .serial_number(x509.random_serial_number()).not_valid_before(now - _dt.timedelta(minutes=5))
            .not_valid_after(now + _dt.timedelta(days=int(valid_days)))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                         content_commitment=False, key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
            .sign(key, hashes.SHA256()))
    pair = CertPair(out_dir / "ca.pem", out_dir / "ca.key")
    pair.cert.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    _write_private(pair.key, _key_pem(key))
    return pair


def make_cert(ca: CertPair, out_dir: Path, name: str, *, hosts=(), server: bool = False,
              valid_days: int = DEFAULT_VALID_DAYS) -> CertPair:
    """A certificate ``<out_dir>/<name>.pem`` / ``<name>.key`` signed by ``ca``, common name ``name``;
    ``hosts`` (DNS names or IP addresses) go into subjectAltName (required for a server: the
    router's addresses the clients connect to). ``server`` selects serverAuth, else clientAuth."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.x509.oid import ExtendedKeyUsageOID

    name = _check_name(name)
    hosts = list(hosts)
    if server and not hosts:
        raise ValueError("a server certificate needs at least one host name or IP address")
    ca_cert = x509.load_pem_x509_certificate(Path(ca.cert).read_bytes())
    ca_key = serialization.load_pem_private_key(Path(ca.key).read_bytes(), password=None)
    key = _new_key()
    now = _dt.datetime.now(_dt.timezone.utc)
    b = (x509.CertificateBuilder().subject_name(_name(name)).issuer_name(ca_cert.subject)
         .public_key(key.public_key()).serial_number(x509.random_serial_number())
         .not_valid_before(now - _dt.timedelta(minutes=5)).not_valid_after(now + _dt.timedelta(days=int(valid_days)))
         .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
         .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=False, crl_sign=False,
                                      content_commitment=False, key_encipherment=False, data_encipherment=False,
                                      key_agreement=True, encipher_only=False, decipher_only=False), critical=True)
         .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH if server
                                               else ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
         .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False))
    if hosts:
        b = b.add_extension(x509.SubjectAlternativeName(_san(hosts)), critical=False)
    cert = b.sign(ca_key, hashes.SHA256())
    out_dir = Path(out_dir)
    pair = CertPair(out_dir / f"{name}.pem", out_dir / f"{name}.key")
    out_dir.mkdir(parents=True, exist_ok=True)
    pair.cert.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    _write_private(pair.key, _key_pem(key))
    return pair


def make_test_certs(out_dir: Path, clients, *, router_hosts=("localhost", "127.0.0.1"),
                    valid_days: int = DEFAULT_VALID_DAYS) -> CertSet:
    """A CA, a router certificate for ``router_hosts`` and one client certificate per name in
    ``clients`` (e.g. :func:`companion.mesh.security.principals`), all in ``out_dir``."""
    names = [_check_name(n) for n in clients]
    if len(set(names)) != len(names) or ROUTER_NAME in names or "ca" in names:
        raise ValueError(f"client names must be unique and not {ROUTER_NAME!r} / 'ca': {names}")
    ca = make_ca(out_dir, valid_days=valid_days)
    router = make_cert(ca, out_dir, ROUTER_NAME, hosts=router_hosts, server=True, valid_days=valid_days)
    return CertSet(ca, router, {n: make_cert(ca, out_dir, n, valid_days=valid_days) for n in names})


def main(argv: list[str] | None = None) -> int:
    """``scripts/make_test_certs``: CA + router + client certificates for a mission."""
    import argparse


    ap = argparse.ArgumentParser(prog="make_test_certs", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, required=True, help="folder for ca.pem/key, router.pem/key, <name>.pem/key")
    ap.add_argument("--uavs", type=int, nargs="+", default=[1, 2, 3, 4, 5], metavar="ID",
                    help="UAV ids: one client certificate uav<ID> each (default 1 2 3 4 5)")
    ap.add_argument("--host", action="append", default=[], metavar="NAME_OR_IP",
                    help="router host name / IP the clients connect to (repeatable; default localhost, 127.0.0.1)")
    ap.add_argument("--days", type=int, default=DEFAULT_VALID_DAYS, help="validity (default %(default)s days)")
    a = ap.parse_args(argv)
    cs = make_test_certs(a.out, principals(a.uavs), router_hosts=a.host or ("localhost", "127.0.0.1"),
                         valid_days=a.days)
    print(f"CA {cs.ca.cert}\nrouter {cs.router.cert} (hosts: {', '.join(a.host or ['localhost', '127.0.0.1'])})")
    for n, p in cs.clients.items():
        print(f"client {n}: {p.cert}")
    return 0
