"""``pihr cert``: a self-signed certificate for a lab's server, so that ``pihr serve --tls-cert``
can serve wss:// and https:// without a public CA (a lab server has none), and its SHA-256 for
the clients to pin (``pihr track --tls-fingerprint``, the Unity client's pinned fingerprint)."""

from __future__ import annotations

import argparse
import datetime as dt
import hashlib
import ipaddress
import os
from pathlib import Path


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("cert", help="make a self-signed TLS certificate for the server (pihr serve --tls-cert)",
                       description="Write cert.pem and key.pem (EC P-256, mode 0600) for the lab's server and "
                                   "print the certificate's SHA-256 fingerprint, which the clients pin.")
    p.add_argument("--out", type=Path, required=True, help="folder for cert.pem and key.pem")
    p.add_argument("--name", action="append", required=True, metavar="HOST-OR-IP",
                   help="a name the clients reach the server by (repeatable): an IP address becomes an IP SAN, "
                        "anything else a DNS SAN; the first is the subject's common name")
    p.add_argument("--days", type=int, default=825, help="validity in days")
    p.add_argument("--force", action="store_true", help="overwrite an existing cert.pem / key.pem")
    p.set_defaults(func=run)


def make(names: list[str], days: int = 825) -> tuple[bytes, bytes]:
    """(certificate PEM, unencrypted private key PEM) of a self-signed EC P-256 certificate for ``names``."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    key = ec.generate_private_key(ec.SECP256R1())
    sans: list[x509.GeneralName] = []
    for n in names:
        try:
            sans.append(x509.IPAddress(ipaddress.ip_address(n)))
        except ValueError:
            sans.append(x509.DNSName(n))
    subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, names[0]),
                         x509.NameAttribute(NameOID.ORGANIZATION_NAME, "pihr lab server")])
    now = dt.datetime.now(dt.UTC)
    cert = (x509.CertificateBuilder().subject_name(subject).issuer_name(subject).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5)).not_valid_after(now + dt.timedelta(days=days))
            .add_extension(x509.SubjectAlternativeName(sans), critical=False)
            # a CA as well, so that the certificate itself can be a client's --tls-ca file
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, content_commitment=False,
                                         key_encipherment=False, data_encipherment=False, key_agreement=False,
                                         crl_sign=False, encipher_only=False, decipher_only=False), critical=True)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH]), critical=False)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
            .sign(key, hashes.SHA256()))
    key_pem = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                serialization.NoEncryption())
    return cert.public_bytes(serialization.Encoding.PEM), key_pem


def fingerprint_of(cert_pem: bytes) -> str:
    """The SHA-256 of the DER certificate, colon-separated uppercase hex."""
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization
    der = x509.load_pem_x509_certificate(cert_pem).public_bytes(serialization.Encoding.DER)
    return ":".join(f"{b:02X}" for b in hashlib.sha256(der).digest())


def run(args: argparse.Namespace) -> int:
    from pihr.server.extras import require
    require("tls", "cert")
    import sys

    cert_path, key_path = args.out / "cert.pem", args.out / "key.pem"
    if not args.force and (cert_path.exists() or key_path.exists()):
        print(f"pihr cert: {cert_path} or {key_path} exists (--force to replace it: the clients' pinned "
              f"fingerprint changes)", file=sys.stderr)
        return 2
    if args.days < 1:
        print("pihr cert: --days must be at least 1", file=sys.stderr)
        return 2
    cert_pem, key_pem = make(args.name, args.days)
    args.out.mkdir(parents=True, exist_ok=True)
    if key_path.exists():
        key_path.unlink()
    fd = os.open(key_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)  # never readable by others, not even briefly
    with os.fdopen(fd, "wb") as f:
        f.write(key_pem)
    os.chmod(key_path, 0o600)  # whatever the umask
    cert_path.write_bytes(cert_pem)
    fp = fingerprint_of(cert_pem)
    host = args.name[0]
    print(f"pihr cert: wrote {cert_path} and {key_path} (key mode 0600) for {', '.join(args.name)}, "
          f"valid {args.days} days")
    print(f"pihr cert: SHA-256 fingerprint {fp}")
    print(f"pihr cert: serve with   pihr serve --scene … --host {host} --tls-cert {cert_path} --tls-key {key_path}")
    print(f"pihr cert: clients pin  pihr track --server wss://{host}:8765/ws --tls-fingerprint {fp} …")
    print(f"pihr cert:              (or pass {cert_path} as --tls-ca; Unity: the Tls Fingerprint field)")
    return 0
