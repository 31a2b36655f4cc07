"""Ed25519 signatures on coefficient files: who vouches for a file, not only that it is intact.

The ``sha256`` of a coefficient file proves it was not damaged, but anyone can recompute it
after an edit. A signature over the same canonical bytes (RFC 8785, without ``sha256`` and
``signature``; :func:`protocol.coefficients.canonical_bytes`) can only be made with a private
key, and a loader given :class:`TrustedKeys` accepts only files signed by one of them::

    "signature": {"alg": "Ed25519", "key_id": "<16 hex digits>", "value": "<base64, 64 bytes>"}

A key's id is the first 16 hex digits of the SHA-256 of its raw 32-byte public key. Keys are
PEM files: ``NAME.key`` (PKCS8, unencrypted, mode 0600: keep it off the runtime) and
``NAME.pub`` (SubjectPublicKeyInfo: copy it into the runtime's trusted-keys directory).
"""

from __future__ import annotations

import base64
import binascii
import contextlib
import hashlib
import os
import re
from dataclasses import dataclass
from itertools import islice
from pathlib import Path
from typing import Any, Mapping

from cryptography.exceptions import InvalidSignature, UnsupportedAlgorithm
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

from protocol.coefficients import CoefficientError, canonical_bytes, check_seal, document_signature
from protocol.errors import ConfigurationError
from protocol.key_files import read_private_key, read_regular_file, tampering

ALGORITHM = "Ed25519"
MAX_TRUSTED_KEYS = 256  # *.pub files in a trusted-keys directory
MAX_KEY_FILE_BYTES = 4096  # an Ed25519 PEM file is about 120 bytes
_KEY_NAME = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9_.-]{0,63}")  # one file name stem, no path


class SignatureError(CoefficientError):
    """A coefficient file's signature is refused (``field`` is ``$.signature``): unsigned, by
    an untrusted key, not matching the content, or of an unsupported algorithm."""

    def __init__(self, reason: str) -> None:
        super().__init__("$.signature", reason)


class KeyFileError(ConfigurationError):
    """A key file or trusted-keys directory is unusable; ``field`` is its path."""


@dataclass(frozen=True)
class TrustedKey:
    """One public key a loader accepts signatures from."""

    key_id: str
    name: str  # the file it was read from, for messages
    public_key: Ed25519PublicKey


def key_id(public_key: Ed25519PublicKey) -> str:
    """First 16 hex digits of the SHA-256 of the raw 32-byte public key."""
    raw = public_key.public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)
    return hashlib.sha256(raw).hexdigest()[:16]


def generate_keypair(directory: str | Path, name: str) -> tuple[Path, Path]:
    """Write a new key pair ``DIRECTORY/NAME.key`` (PKCS8 PEM, unencrypted, mode 0600) and
    ``DIRECTORY/NAME.pub`` (SubjectPublicKeyInfo PEM); never overwrites either."""
    if not isinstance(name, str) or not _KEY_NAME.fullmatch(name):
        raise KeyFileError("name", f"{name!r} must be a file name stem (letters, digits, '_', '-', '.'; at most 64)")
    root = Path(directory)
    key_path, pub_path = root / f"{name}.key", root / f"{name}.pub"
    for path in (key_path, pub_path):
        if path.exists():
            raise KeyFileError(str(path), "already exists; a key is never overwritten")
    private = Ed25519PrivateKey.generate()
    key_pem = private.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                    serialization.NoEncryption())
    pub_pem = private.public_key().public_bytes(serialization.Encoding.PEM,
                                                serialization.PublicFormat.SubjectPublicKeyInfo)
    try:
        root.mkdir(mode=0o755, parents=True, exist_ok=True)  # not group-writable under umask 002
        write_all_new([(key_path, key_pem, 0o600), (pub_path, pub_pem, 0o644)])
    except OSError as exc:
        raise KeyFileError(str(exc.filename or root), f"cannot write the key pair: {exc.strerror or exc}") from exc
    return key_path, pub_path


def write_new(path: Path, data: bytes, mode: int, created: list | None = None) -> None:
    """Create ``path`` with ``data``, readable as ``mode`` allows; OSError if it exists. A write
    that fails or is interrupted leaves no file behind (a part of one would be refused as existing
    next time). ``created``: (path, status) is appended to it as soon as the file exists, so a
    caller can remove it again (:func:`write_all_new`)."""
    # O_EXCL: never replace a key; the mode is set at creation, so a private key is never
    # readable by others, not even for a moment (fchmod: the umask can only narrow it).
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
    try:
        status = os.fstat(fd)  # this very file, whatever the path names later
        if created is not None:
            created.append((path, status))
        os.fchmod(fd, mode)
        with os.fdopen(os.dup(fd), "wb") as fh:  # writes it all (a bare os.write may write part)
            fh.write(data)
    except BaseException:
        _remove_if_same(path, os.fstat(fd))
        raise
    finally:
        os.close(fd)


def write_all_new(files: list[tuple[Path, bytes, int]]) -> None:
    """:func:`write_new` for each (path, bytes, mode), all or none: if one fails or the run is
    interrupted, those created are removed again (the OSError names the file that failed)."""
    created: list[tuple[Path, os.stat_result]] = []
    try:
        for path, data, mode in files:
            try:
                write_new(path, data, mode, created)
            except OSError as exc:
                exc.filename = exc.filename or str(path)
                raise
    except BaseException:
        for path, status in created:
            _remove_if_same(path, status)
        raise


def _remove_if_same(path: Path, status: os.stat_result) -> None:
    """Remove ``path`` if it is still the file of ``status`` (a file put there since is another's;
    errors are ignored: the error that made this necessary is the one to report)."""
    with contextlib.suppress(OSError):
        now = os.lstat(path)
        if (now.st_dev, now.st_ino) == (status.st_dev, status.st_ino):
            os.unlink(path)


def sign_document(document: Mapping[str, Any], key_path: str | Path) -> dict[str, Any]:
    """A copy of the sealed ``document`` with a ``signature`` by the private key at
    ``key_path`` over its canonical bytes (the ``sha256`` stays valid: it covers the same
    bytes). A stale ``sha256`` is refused: signing would vouch for content nobody sealed."""
    private = _private_key(key_path)
    if not isinstance(document, Mapping):
        raise CoefficientError("$", f"must be an object, got {type(document).__name__}")
    digest = check_seal(document)
    value = base64.b64encode(private.sign(canonical_bytes(document))).decode("ascii")
    signed = {k: v for k, v in document.items() if k not in ("signature", "sha256")}
    signed["signature"] = {"alg": ALGORITHM, "key_id": key_id(private.public_key()), "value": value}
    signed["sha256"] = digest
    return signed


def _private_key(path: str | Path) -> Ed25519PrivateKey:
    data = _read_private_key_file(path)
    try:
        key = serialization.load_pem_private_key(data, password=None)
    except (TypeError, ValueError, UnsupportedAlgorithm):  # TypeError: it is encrypted
        raise KeyFileError(str(path), "not an unencrypted PEM private key (fieldloop keys new writes one)") from None
    if not isinstance(key, Ed25519PrivateKey):
        raise KeyFileError(str(path), f"not an {ALGORITHM} private key")
    return key


def _read_private_key_file(path: str | Path) -> bytes:
    """The private key file's bytes; refused unless it is its owner's alone (protocol.key_files)."""
    try:
        return read_private_key(path, MAX_KEY_FILE_BYTES)
    except ConfigurationError as exc:
        raise KeyFileError(exc.field, exc.reason) from None


@dataclass(frozen=True)
class TrustedKeys:
    """The public keys a loader accepts signatures from (``load`` a directory of them)."""

    keys: tuple[TrustedKey, ...]
    source: str

    @classmethod
    def load(cls, directory: str | Path) -> TrustedKeys:
        """Every ``*.pub`` file in ``directory``: at most :data:`MAX_TRUSTED_KEYS` files of at
        most :data:`MAX_KEY_FILE_BYTES` each, every one an Ed25519 public key, at least one; the
        directory and each file replaceable by no other account."""
        root = Path(directory)
        if not root.is_dir():
            raise KeyFileError(str(root), "not a directory (of *.pub files)")
        replaceable = tampering(root.stat())  # whoever may add a file here may add a key
        if replaceable is not None:
            raise KeyFileError(str(root), replaceable)
        files = sorted(islice(root.glob("*.pub"), MAX_TRUSTED_KEYS + 1))
        if len(files) > MAX_TRUSTED_KEYS:
            raise KeyFileError(str(root), f"more than {MAX_TRUSTED_KEYS} *.pub files")
        if not files:
            raise KeyFileError(str(root), "no *.pub files: no signature could be trusted")
        return cls(keys=tuple(load_public_key(path) for path in files), source=str(root))

    @property
    def key_ids(self) -> tuple[str, ...]:
        return tuple(k.key_id for k in self.keys)

    def verify(self, document: Mapping[str, Any]) -> str:
        """The id of the trusted key whose signature ``document`` carries, recomputing the
        canonical bytes (the ``sha256`` field is not relied on); :class:`SignatureError`
        otherwise."""
        if not isinstance(document, Mapping):
            raise CoefficientError("$", f"must be an object, got {type(document).__name__}")
        signature = document_signature(document)
        if signature is None:
            raise SignatureError("unsigned")
        if signature.alg != ALGORITHM:
            raise SignatureError(f"unsupported algorithm {signature.alg!r} (signatures are {ALGORITHM})")
        key = next((k for k in self.keys if k.key_id == signature.key_id), None)
        if key is None:
            trusted = ", ".join(f"{k.key_id} ({k.name})" for k in self.keys)
            raise SignatureError(f"signed by key {signature.key_id}, which is not trusted (trusted: {trusted})")
        try:
            key.public_key.verify(base64.b64decode(signature.value, validate=True), canonical_bytes(document))
        except (binascii.Error, InvalidSignature):
            raise SignatureError("signature does not match the file's content (tampered?)") from None
        return key.key_id


def load_public_key(path: str | Path) -> TrustedKey:
    """The Ed25519 public key in the PEM file at ``path`` (at most MAX_KEY_FILE_BYTES), a file no
    other account may replace (protocol.key_files.tampering)."""
    path = Path(path)
    try:
        data = read_regular_file(path, MAX_KEY_FILE_BYTES)
    except ConfigurationError as exc:
        raise KeyFileError(exc.field, exc.reason) from None
    try:
        public = serialization.load_pem_public_key(data)
    except (ValueError, UnsupportedAlgorithm):
        raise KeyFileError(str(path), "not a PEM public key") from None
    if not isinstance(public, Ed25519PublicKey):
        raise KeyFileError(str(path), f"not an {ALGORITHM} public key")
    return TrustedKey(key_id=key_id(public), name=path.name, public_key=public)
