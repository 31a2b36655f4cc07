"""A bench's TLS identities: one certificate authority and a key and certificate per role.

Zenoh's mutual TLS and its access control (runtime.zenoh_link.secure_config) name a peer by
the common name of its certificate, so the role *is* the common name: ``fieldloop-operator``,
``fieldloop-runtime``, ``fieldloop-plant``. A certificate directory holds::

    ca.pem                             the bench CA's certificate (self-signed)
    <role>.pem, <role>.key             each role's certificate (signed by the CA) and key

The CA's private key is not in it: whoever holds that key can issue any identity, and the
directory's files go to the bench's hosts. It is kept only where asked, outside the directory;
by default it is not kept at all, so the bench's identities are the ones issued with it (a new
role, or a replacement for a leaked key, takes a new bench CA).

Keys are ECDSA P-256 (PKCS8 PEM, unencrypted, mode 0600); every certificate names
``127.0.0.1`` and ``localhost`` (and any further hosts given) so a TLS peer can check the name
of the one it connects to. Nothing is ever overwritten.
"""

from __future__ import annotations

import datetime
import ipaddress
import os
import re
from pathlib import Path
from typing import Sequence

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from protocol.bench_identity import ROLES, CertificateError, check_role, common_name, role_files
from protocol.signing import write_all_new

DEFAULT_HOSTS = ("127.0.0.1", "localhost")
DEFAULT_DAYS = 365
CA_NAME = "fieldloop bench CA"
_HOST = re.compile(r"[A-Za-z0-9]([A-Za-z0-9.-]{0,251}[A-Za-z0-9])?")


def new_bench_certs(directory: str | Path, roles: Sequence[str] = ROLES, hosts: Sequence[str] = DEFAULT_HOSTS,
                    days: int = DEFAULT_DAYS, ca_key: str | Path | None = None) -> tuple[Path, ...]:
    """Write a new CA's certificate and one identity per role into ``directory`` (created if
    missing); returns the files written. ``ca_key``: the file to keep the CA's private key in
    (mode 0600), outside ``directory``; None: it is not kept. Refuses before writing anything if
    one of the files exists."""
    roles = _unique_roles(roles)
    names = _subject_alt_names(hosts)
    if not 1 <= days <= 3650:
        raise CertificateError("days", f"{days}: expected 1..3650")
    root = Path(directory)
    ca_key = None if ca_key is None else _ca_key_file(Path(ca_key), root)
    targets = [] if ca_key is None else [ca_key]
    targets.append(root / "ca.pem")
    for role in roles:
        files = role_files(root, role)
        targets += [files.certificate, files.key]
    for path in targets:
        if os.path.lexists(path):  # a dangling link too: the file would be created where it points
            raise CertificateError(str(path), "already exists; certificates and keys are never overwritten")
    signer = ec.generate_private_key(ec.SECP256R1())
    ca_cert = _ca_certificate(signer, days)
    issued = [(role, *_role_certificate(role, signer, ca_cert, names, days)) for role in roles]
    contents = [] if ca_key is None else [(_key_pem(signer), 0o600)]
    contents.append((_pem(ca_cert), 0o644))
    for _, key, cert in issued:
        contents += [(_pem(cert), 0o644), (_key_pem(key), 0o600)]
    try:
        root.mkdir(mode=0o755, parents=True, exist_ok=True)  # not group-writable under umask 002
        write_all_new([(path, data, mode) for path, (data, mode) in zip(targets, contents)])
    except OSError as exc:
        where = str(exc.filename or root)
        raise CertificateError(where, f"cannot write the certificates: {exc.strerror or exc}") from exc
    return tuple(targets)


def _ca_key_file(path: Path, root: Path) -> Path:
    """``path``, where the CA key may be kept: in an existing directory, not inside ``root``
    (whose files go to the bench's hosts: whoever holds the CA key can issue any identity)."""
    try:
        inside = path.resolve().is_relative_to(root.resolve())
    except (OSError, RuntimeError) as exc:  # a loop of links
        raise CertificateError(str(path), f"cannot be resolved: {exc}") from exc
    if inside:
        raise CertificateError(str(path), f"inside {root}, whose files go to the bench's hosts; whoever holds the "
                                          f"CA key can issue any identity: keep it elsewhere")
    if not path.parent.is_dir():
        raise CertificateError(str(path), f"no directory {path.parent} to keep the CA key in")
    return path


def _unique_roles(roles: Sequence[str]) -> tuple[str, ...]:
    if not roles:
        raise CertificateError("roles", f"none given: expected some of {', '.join(ROLES)}")
    for role in roles:
        check_role(role)
    return tuple(dict.fromkeys(roles))


def _subject_alt_names(hosts: Sequence[str]) -> x509.SubjectAlternativeName:
    """IP addresses as IP entries and names as DNS entries (a TLS client checks the one it dialled)."""
    entries: list[x509.GeneralName] = []
    for host in dict.fromkeys(hosts):
        try:
            entries.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            if not _HOST.fullmatch(host):
                raise CertificateError("host", f"{host!r}: expected an IP address or a DNS name") from None
            entries.append(x509.DNSName(host))
    if not entries:
        raise CertificateError("host", "none given: a certificate must name its host (e.g. 127.0.0.1)")
    return x509.SubjectAlternativeName(entries)


def _validity(builder: x509.CertificateBuilder, days: int) -> x509.CertificateBuilder:
    # A few minutes back: a peer whose clock runs slightly behind still accepts a fresh certificate.
    now = datetime.datetime.now(datetime.timezone.utc)
    return builder.not_valid_before(now - datetime.timedelta(minutes=5)).not_valid_after(
        now + datetime.timedelta(days=days))


def _ca_certificate(key: ec.EllipticCurvePrivateKey, days: int) -> x509.Certificate:
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, CA_NAME)])
    public = key.public_key()
    builder = (x509.CertificateBuilder().subject_name(name).issuer_name(name).public_key(public)
               .serial_number(x509.random_serial_number())
               .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
               .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False,
                                            key_encipherment=False, data_encipherment=False, key_agreement=False,
                                            key_cert_sign=True, crl_sign=True, encipher_only=False,
                                            decipher_only=False), critical=True)
               .add_extension(x509.SubjectKeyIdentifier.from_public_key(public), critical=False))
    return _validity(builder, days).sign(key, hashes.SHA256())


def _role_certificate(role: str, ca_key: ec.EllipticCurvePrivateKey, ca_cert: x509.Certificate,
                      names: x509.SubjectAlternativeName, days: int
                      ) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    """A key and a certificate for both ends of a TLS link: a Zenoh peer listens and connects."""
    key = ec.generate_private_key(ec.SECP256R1())
    public = key.public_key()
    ca_ski = ca_cert.extensions.get_extension_for_class(x509.SubjectKeyIdentifier).value
    builder = (x509.CertificateBuilder()
               .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name(role))]))
               .issuer_name(ca_cert.subject).public_key(public).serial_number(x509.random_serial_number())
               .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
               .add_extension(x509.KeyUsage(digital_signature=True, content_commitment=False,
                                            key_encipherment=False, data_encipherment=False, key_agreement=False,
                                            key_cert_sign=False, crl_sign=False, encipher_only=False,
                                            decipher_only=False), critical=True)
               .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                     ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
               .add_extension(names, critical=False)
               .add_extension(x509.SubjectKeyIdentifier.from_public_key(public), critical=False)
               .add_extension(x509.AuthorityKeyIdentifier.from_issuer_subject_key_identifier(ca_ski),
                              critical=False))
    return key, _validity(builder, days).sign(ca_key, hashes.SHA256())


def _pem(cert: x509.Certificate) -> bytes:
    return cert.public_bytes(serialization.Encoding.PEM)


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())
