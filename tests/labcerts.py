"""Certificates for tests, made with the `cryptography` package: a lab's CA, host certificates
for an address, and the Zenoh TLS fragment docs/LINK.md shows (tests/test_link_tls.py on
loopback, tests/integration/test_netbed.py across network namespaces)."""

from __future__ import annotations

import datetime
import ipaddress
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID


def _name(common: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common)])


def _pem_key(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )


def make_ca(folder: Path, name: str) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    """A self-signed CA, valid for a day, written as <name>-ca.pem."""
    key = ec.generate_private_key(ec.SECP256R1())
    now = datetime.datetime.now(datetime.UTC)
    cert = (
        x509.CertificateBuilder()
        .subject_name(_name(f"{name} CA"))
        .issuer_name(_name(f"{name} CA"))
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=1))
        .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
        .sign(key, hashes.SHA256())
    )
    (folder / f"{name}-ca.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    return key, cert


def make_host(
    folder: Path,
    name: str,
    ca: tuple[ec.EllipticCurvePrivateKey, x509.Certificate],
    address: str = "127.0.0.1",
) -> tuple[Path, Path]:
    """A host certificate for `address` (and localhost) signed by `ca`: (cert, key) files."""
    ca_key, ca_cert = ca
    key = ec.generate_private_key(ec.SECP256R1())
    now = datetime.datetime.now(datetime.UTC)
    cert = (
        x509.CertificateBuilder()
        .subject_name(_name(name))
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=1))
        .add_extension(
            x509.SubjectAlternativeName(
                [x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address(address))]
            ),
            critical=False,
        )
        .sign(ca_key, hashes.SHA256())
    )
    cert_path, key_path = folder / f"{name}.pem", folder / f"{name}-key.pem"
    cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    key_path.write_bytes(_pem_key(key))
    return cert_path, key_path


def tls_fragment(
    folder: Path, ca_file: Path, host: tuple[Path, Path], usrpwd: dict[str, str] | None = None
) -> Path:
    """docs/LINK.md's mutual-TLS fragment for one host (and user/password authentication,
    if given), written next to its certificate; the file for `network.zenoh_config`."""
    cert, key = host
    conf = folder / f"{cert.stem}.json5"
    auth = ""
    if usrpwd:
        fields = ", ".join(f'{k}: "{v}"' for k, v in usrpwd.items())
        auth = f", auth: {{ usrpwd: {{ {fields} }} }}"
    conf.write_text(
        "{ transport: { link: { tls: {\n"
        f'    root_ca_certificate: "{ca_file}",\n'
        f'    listen_certificate: "{cert}", listen_private_key: "{key}",\n'
        "    enable_mtls: true,\n"
        f'    connect_certificate: "{cert}", connect_private_key: "{key}" }} }}{auth} }} }}\n'
    )
    return conf
