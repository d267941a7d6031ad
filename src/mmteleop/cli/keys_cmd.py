"""``mmteleop keys new DIR``: the secret and a test CA with slave and master certificates.

Writes into DIR (created; files owner-only, 0600, never overwritten):

- ``secret.key``: 32 random bytes in hex, the message authentication's secret
  (:mod:`mmteleop.channel.auth`);
- ``ca.pem``: a self-signed CA certificate (its private key is not kept: no further
  certificate can be issued from it, make a new folder instead);
- ``slave.pem`` / ``slave.key``: the slave's (server) certificate for the ``--host``
  names and addresses (default localhost, 127.0.0.1, ::1), and its key;
- ``master.pem`` / ``master.key``: the master's (client) certificate, and its key.

For a test or lab setup: Zenoh's mutual TLS (``--tls-dir DIR``) then admits only peers
with a certificate of this CA. Keys are ECDSA P-256, certificates valid for a year.
"""

from __future__ import annotations

import argparse
import datetime
import ipaddress
import secrets
from pathlib import Path

from mmteleop.channel.auth import SECRET_SIZE, write_private
from mmteleop.errors import ConfigError

FILES = ("secret.key", "ca.pem", "slave.pem", "slave.key", "master.pem", "master.key")
DEFAULT_HOSTS = ("localhost", "127.0.0.1", "::1")


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``keys new``."""
    k = sub.add_parser("keys", help="make the secret and certificates of a secure live link")
    ks = k.add_subparsers(dest="keys_command", metavar="ACTION", required=True)
    n = ks.add_parser(
        "new",
        help="write a secret, a test CA and slave/master certificates into DIR",
        description="Write secret.key, ca.pem, slave.pem/.key, master.pem/.key into DIR "
        "(owner-only files) for `mmteleop slave|master --tls-dir DIR`. Copy DIR to both machines.",
    )
    n.add_argument("dir", metavar="DIR")
    n.add_argument(
        "--host",
        action="append",
        default=[],
        help="a name or address the master connects to, in the slave's certificate "
        f"(repeatable; default {', '.join(DEFAULT_HOSTS)})",
    )
    n.set_defaults(func=cmd_new)


def cmd_new(args: argparse.Namespace) -> int:
    """Write the files; print where."""
    d = Path(args.dir)
    if any((d / f).exists() for f in FILES):
        raise ConfigError(
            str(d), "a folder without secret.key, *.pem and *.key files (nothing is overwritten)"
        )
    d.mkdir(parents=True, exist_ok=True)
    write_keys(d, tuple(args.host) or DEFAULT_HOSTS)
    print(f"wrote {', '.join(FILES)} to {d}; copy the folder to both machines (scp -rp)")
    return 0


def write_keys(d: Path, hosts: tuple[str, ...]) -> None:
    """Write :data:`FILES` into the folder ``d`` (the slave's certificate names ``hosts``)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    now = datetime.datetime.now(datetime.UTC)

    def name(cn: str) -> x509.Name:
        return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])

    def cert(cn: str, key: ec.EllipticCurvePrivateKey, issuer: x509.Name, signer: ec.EllipticCurvePrivateKey,
             ca: bool, *ext: x509.ExtensionType) -> x509.Certificate:  # fmt: skip
        b = x509.CertificateBuilder(
            issuer_name=issuer, subject_name=name(cn), public_key=key.public_key(),
            serial_number=x509.random_serial_number(), not_valid_before=now,
            not_valid_after=now + datetime.timedelta(days=365),
        )  # fmt: skip
        b = b.add_extension(x509.BasicConstraints(ca=ca, path_length=None), critical=True)
        for e in ext:
            b = b.add_extension(e, critical=False)
        return b.sign(signer, hashes.SHA256())

    def san(h: str) -> x509.GeneralName:
        try:
            return x509.IPAddress(ipaddress.ip_address(h))
        except ValueError:
            return x509.DNSName(h)

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca = cert("mmteleop test CA", ca_key, name("mmteleop test CA"), ca_key, True)
    write_private(d / "secret.key", secrets.token_bytes(SECRET_SIZE).hex().encode() + b"\n")
    write_private(d / "ca.pem", ca.public_bytes(serialization.Encoding.PEM))
    for role, usage, ext in (
        ("slave", ExtendedKeyUsageOID.SERVER_AUTH, [x509.SubjectAlternativeName([san(h) for h in hosts])]),
        ("master", ExtendedKeyUsageOID.CLIENT_AUTH, []),
    ):
        key = ec.generate_private_key(ec.SECP256R1())
        c = cert(f"mmteleop {role}", key, ca.subject, ca_key, False, x509.ExtendedKeyUsage([usage]), *ext)
        write_private(d / f"{role}.pem", c.public_bytes(serialization.Encoding.PEM))
        pem = key.private_bytes(
            serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
        )
        write_private(d / f"{role}.key", pem)
