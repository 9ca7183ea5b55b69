"""A small certificate authority for one fleet's Zenoh TLS / mTLS (``gcs certs``).

One CA signs a certificate for each router (server names and IP addresses in its SAN), the
supervisor and every agent ``agent-K``. The certificate's common name is the identity the
router's access-control list matches (``cert_common_names``), so with mTLS an agent can be
allowed to publish only its own state key. Keys are ECDSA P-256; files are PEM, keys written
readable by the owner only.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID


def _name(cn: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def _write(path: Path, key: ec.EllipticCurvePrivateKey, cert: x509.Certificate) -> None:
    path.with_suffix(".pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    kp = path.with_suffix(".key")
    kp.write_bytes(
        key.private_bytes(
            serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
        )
    )
    os.chmod(kp, 0o600)


def _sans(hosts: list[str]) -> list[x509.GeneralName]:
    out: list[x509.GeneralName] = []
    for h in hosts:
        try:
            out.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            out.append(x509.DNSName(h))
    return out


def make_ca(
    out_dir: Path, name: str = "formation-ca", days: int = 365
) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    """A self-signed CA written to ``out_dir/ca.pem`` and ``ca.key``."""
    key = ec.generate_private_key(ec.SECP256R1())
    now = dt.datetime.now(dt.UTC)
    cert = (
        x509.CertificateBuilder()
        .subject_name(_name(name))
        .issuer_name(_name(name))
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(False, False, False, False, False, True, True, False, False), critical=True
        )
        .sign(key, hashes.SHA256())
    )
    out_dir.mkdir(parents=True, exist_ok=True)
    _write(out_dir / "ca", key, cert)
    return key, cert


def issue(
    out_dir: Path,
    cn: str,
    ca: tuple[ec.EllipticCurvePrivateKey, x509.Certificate],
    hosts: list[str] | None = None,
    days: int = 365,
) -> Path:
    """A certificate for ``cn`` signed by ``ca`` (server and client use; ``hosts`` in its SAN),
    written to ``out_dir/<cn>.pem`` and ``<cn>.key``; returns the ``.pem`` path."""
    ca_key, ca_cert = ca
    key = ec.generate_private_key(ec.SECP256R1())
    now = dt.datetime.now(dt.UTC)
    b = (
        x509.CertificateBuilder()
        .subject_name(_name(cn))
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
            critical=False,
        )
        .add_extension(x509.SubjectAlternativeName(_sans(hosts or [cn])), critical=False)
    )
    _write(out_dir / cn, key, b.sign(ca_key, hashes.SHA256()))
    return (out_dir / cn).with_suffix(".pem")


def fleet_pki(out_dir: Path, n_agents: int, router_hosts: list[str]) -> list[Path]:
    """CA, ``router`` (for ``router_hosts``), ``supervisor`` and ``agent-1 .. agent-n``."""
    ca = make_ca(out_dir)
    paths = [out_dir / "ca.pem", issue(out_dir, "router", ca, router_hosts)]
    paths.append(issue(out_dir, "supervisor", ca))
    paths += [issue(out_dir, f"agent-{k}", ca) for k in range(1, n_agents + 1)]
    return paths
