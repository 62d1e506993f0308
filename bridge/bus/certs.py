"""Throw-away TLS material for a Zenoh router and its clients (tests and labs): one CA and one
certificate per host, made with the ``cryptography`` package.

    <dir>/ca.pem            the CA certificate (give it to every client: root_ca_certificate)
    <dir>/ca.key            the CA's private key (0600; only needed to make more certificates)
    <dir>/<host>.pem        a certificate for <host>, signed by the CA (server and client use)
    <dir>/<host>.key        its private key (0600)

A host name that is an IP address goes in the certificate as an IP subject-alternative name,
anything else as a DNS name; a Zenoh client checks the name it connected to against it.
Keys are ECDSA P-256; certificates are valid for ``days`` days from now. An existing CA in the
directory is reused, so more hosts can be added later; an existing host certificate is replaced.
Not for production: a real deployment has its own PKI.
"""
from __future__ import annotations

import datetime
import ipaddress
import os
import re
from pathlib import Path

SECRET_FILE_MODE = 0o600  # a private key is readable by its owner only
BACKDATE = datetime.timedelta(minutes=5)  # certificates are valid from a little before now: hosts' clocks differ
MAX_DAYS = 3650  # the longest validity make_certs gives
_HOST_NAME = re.compile(r"^[A-Za-z0-9]([A-Za-z0-9.-]{0,251}[A-Za-z0-9])?$")


def check_host_name(name: str) -> str:
    """A DNS name or an IP address, usable as a file name; ValueError otherwise."""
    try:
        return str(ipaddress.ip_address(name))
    except ValueError:
        pass
    if not _HOST_NAME.match(name) or ".." in name:
        raise ValueError(f"host name {name!r} is neither an IP address nor a DNS name (letters, digits, '-', '.')")
    return name


def _write_private(path: Path, data: bytes) -> None:
    """Write a secret file created with mode 0600 (never readable by others, even briefly)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, SECRET_FILE_MODE)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.chmod(path, SECRET_FILE_MODE)


def _subject(common_name: str):
    from cryptography import x509
    from cryptography.x509.oid import NameOID
    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "formation-sitl"),
                      x509.NameAttribute(NameOID.COMMON_NAME, common_name)])


def _pem_key(key) -> bytes:
    from cryptography.hazmat.primitives import serialization
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _load_or_make_ca(out: Path, days: int):
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec

    cert_path, key_path = out / "ca.pem", out / "ca.key"
    if cert_path.exists() and key_path.exists():
        key = serialization.load_pem_private_key(key_path.read_bytes(), password=None)
        return x509.load_pem_x509_certificate(cert_path.read_bytes()), key
    key = ec.generate_private_key(ec.SECP256R1())
    now = datetime.datetime.now(datetime.timezone.utc)
    name = _subject("formation-sitl test CA")
    cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - BACKDATE).not_valid_after(now + datetime.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                         content_commitment=False, key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
            .sign(key, hashes.SHA256()))
    _write_private(key_path, _pem_key(key))
    cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    return cert, key


def make_certs(out_dir: str | Path, hosts: list[str], days: int = 30) -> dict[str, Path]:
    """Make (or reuse) the CA in ``out_dir`` and one certificate per host; returns the paths
    written, by name (``ca``, and each host)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID

    if not hosts:
        raise ValueError("name at least one host (--host NAME)")
    if not 1 <= days <= MAX_DAYS:
        raise ValueError(f"days must be in 1..{MAX_DAYS}, got {days}")
    names = [check_host_name(h) for h in hosts]
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ca_cert, ca_key = _load_or_make_ca(out, days)
    written = {"ca": out / "ca.pem"}
    now = datetime.datetime.now(datetime.timezone.utc)
    for name in names:
        try:
            san = x509.IPAddress(ipaddress.ip_address(name))
        except ValueError:
            san = x509.DNSName(name)
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (x509.CertificateBuilder().subject_name(_subject(name)).issuer_name(ca_cert.subject)
                .public_key(key.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(now - BACKDATE)
                .not_valid_after(min(now + datetime.timedelta(days=days), ca_cert.not_valid_after_utc))
                .add_extension(x509.SubjectAlternativeName([san]), critical=False)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                      ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
                .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False)
                .sign(ca_key, hashes.SHA256()))
        _write_private(out / f"{name}.key", _pem_key(key))
        (out / f"{name}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        written[name] = out / f"{name}.pem"
    return written
