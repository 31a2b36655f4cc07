"""The files a Zenoh configuration names, read once here and given to the session inline.

Zenoh opens the files its configuration names when a session opens, after anything fieldloop
checked: a file swapped in between (a CA certificate for an attacker's, a key for one of theirs)
would be used unchecked. So each file below is read here once, bounded, from a regular file, and
judged on the file opened (protocol.key_files): a secret must be its owner's alone, a file that
says whom to trust (a certificate, a public key) must be replaceable by nobody else. Its bytes
then go into the configuration in the option's inline form and the path is cleared, so Zenoh
reads no file of these from disk. A secret written inline makes the configuration file itself a
secret, judged so. Two file options are refused (:data:`REFUSED`): usrpwd's ``dictionary_file``,
which Zenoh would read again after any check (it has no inline form, and it is the only way a
listener admits usrpwd peers: use certificates instead), and pubkey's ``known_keys_file``, which
Zenoh 1.x ignores (pubkey authentication would admit any key while the file says otherwise).
"""

from __future__ import annotations

import base64
import json
import os
from dataclasses import dataclass
from pathlib import Path

import zenoh

from protocol.errors import ConfigurationError
from protocol.key_files import exposure, read_regular_file, tampering

MAX_FILE_BYTES = 1024 * 1024  # a certificate chain or a key is a few KiB


@dataclass(frozen=True)
class NamedFile:
    """A configuration ``option`` naming a file; ``inline``: the option holding its content
    instead, ``base64`` or PEM ``text``; ``secret``: its owner's alone (else: replaceable by
    nobody else)."""

    option: str
    inline: str
    encoding: str = "base64"
    secret: bool = False


_TLS = "transport/link/tls"  # QUIC links read the same section
_PUBKEY = "transport/auth/pubkey"
NAMED_FILES = (
    NamedFile(f"{_TLS}/root_ca_certificate", f"{_TLS}/root_ca_certificate_base64"),
    NamedFile(f"{_TLS}/listen_certificate", f"{_TLS}/listen_certificate_base64"),
    NamedFile(f"{_TLS}/connect_certificate", f"{_TLS}/connect_certificate_base64"),
    NamedFile(f"{_TLS}/listen_private_key", f"{_TLS}/listen_private_key_base64", secret=True),
    NamedFile(f"{_TLS}/connect_private_key", f"{_TLS}/connect_private_key_base64", secret=True),
    NamedFile(f"{_PUBKEY}/public_key_file", f"{_PUBKEY}/public_key_pem", "text"),
    NamedFile(f"{_PUBKEY}/private_key_file", f"{_PUBKEY}/private_key_pem", "text", secret=True),
)
REFUSED = {
    "transport/auth/usrpwd/dictionary_file": "Zenoh would read it again after any check (it takes it in no other "
                                             "form): admit peers by certificate (--certs, or TLS in the configuration)",
    f"{_PUBKEY}/known_keys_file": "Zenoh 1.x ignores it: pubkey authentication would admit any key",
}
# Secrets a configuration can hold itself.
INLINE_SECRETS = tuple(f.inline for f in NAMED_FILES if f.secret) + ("transport/auth/usrpwd/password",)


def inline_named_files(config: zenoh.Config, source: str | Path, source_status: os.stat_result) -> None:
    """Read every file ``config`` names (:data:`NAMED_FILES`) into it inline; ``source`` is the
    configuration file, ``source_status`` the status of the file it was read from. ConfigurationError
    naming the option and why (the file missing, not a regular file, too large, a secret not its
    owner's alone, a trust file others could replace; an option given both as a file and inline;
    one of :data:`REFUSED`; the configuration itself holding a secret but exposed)."""
    for option in INLINE_SECRETS:
        if _value(config, option) is not None:
            reason = exposure(source_status)
            if reason is not None:
                raise ConfigurationError(option, f"held in {source}, which is then a private key: {reason}")
    for option, why in REFUSED.items():
        if _value(config, option) is not None:
            raise ConfigurationError(option, f"not supported: {why}")
    for named in NAMED_FILES:
        path = _value(config, named.option)
        if path is None:
            continue
        if _value(config, named.inline) is not None:
            raise ConfigurationError(named.option, f"given both as a file and inline ({named.inline}): give one")
        try:
            data = read_regular_file(path, MAX_FILE_BYTES, exposure if named.secret else tampering)
            inline = _encoded(data, named.encoding)
        except ConfigurationError as exc:
            raise ConfigurationError(named.option, f"{path!r}: {exc.reason}") from None
        config.insert_json5(named.inline, json.dumps(inline))
        config.insert_json5(named.option, "null")


def inline_base64(data: bytes) -> str:
    """``data`` as a ``*_base64`` option of Zenoh's TLS section holds it."""
    return base64.b64encode(data).decode("ascii")


def _encoded(data: bytes, encoding: str) -> str:
    if encoding == "base64":
        return inline_base64(data)
    try:
        return data.decode("ascii")  # PEM
    except UnicodeDecodeError:
        raise ConfigurationError(encoding, "not a PEM file (not ASCII text)") from None


def _value(config: zenoh.Config, option: str):
    return json.loads(config.get_json(option))
