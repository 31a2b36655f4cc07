"""Private key files are their owner's alone: a key that another account may read or replace
is refused, as OpenSSH refuses one.

A key readable by the group or by others is no secret on a shared host: anyone with that access
holds the role it gives (docs/security.md). One writable by them can be swapped for a key of the
attacker's. So every private key fieldloop reads (a TLS identity's key, a signing key, a CAN
command key) must have no permission bits for the group or others, the mode fieldloop's own
key-making commands write (0600), and must belong to the account that reads it or to root: the
owner of a file can read it and change its mode whatever the mode says now (OpenSSH's
``StrictModes`` asks the same of the files that say whom it trusts). Where the operating system
has no such bits and owners (not POSIX), the check does nothing.
"""

from __future__ import annotations

import os
import stat
from collections.abc import Callable
from pathlib import Path

from protocol.errors import ConfigurationError

MAX_PRIVATE_KEY_BYTES = 64 * 1024  # a PEM key: an EC one is ~250 bytes, an 8192-bit RSA one ~6.5 KB


def exposure(status: os.stat_result) -> str | None:
    """Why a private key file with ``status`` (``os.stat``/``os.fstat``) must not be used, or None
    if it may: it must belong to this process's (effective) account or to root, and give the
    group and others no permission bit."""
    if os.name != "posix":
        return None
    reader = os.geteuid()
    if status.st_uid not in (reader, 0):
        return (f"owned by another account (uid {status.st_uid}), which can read or replace it; a private key "
                f"must belong to the account that uses it (uid {reader}) or to root (chown)")
    mode = stat.S_IMODE(status.st_mode)
    if mode & 0o077:
        return (f"mode {mode:04o} lets other accounts read or replace it; a private key must be its owner's "
                f"alone (chmod 600)")
    return None


def read_private_key(path: str | Path, max_bytes: int = MAX_PRIVATE_KEY_BYTES) -> bytes:
    """The bytes of the private key file at ``path``, judged by :func:`exposure` on the file
    opened (its ``fstat``: the file read, not whatever the path names later); ConfigurationError
    naming the path otherwise (missing, unreadable, not a regular file, too large, exposed)."""
    return read_regular_file(path, max_bytes, exposure)


def tampering(status: os.stat_result) -> str | None:
    """Why a file that says whom to trust (a CA certificate, a peer's public key), or the
    directory of such files, with ``status`` must not be used, or None if it may: another account
    than this process's or root, or the group or others, could replace it (it may be readable by
    all)."""
    if os.name != "posix":
        return None
    if status.st_uid not in (os.geteuid(), 0):
        return f"owned by another account (uid {status.st_uid}), which can replace it (chown)"
    mode = stat.S_IMODE(status.st_mode)
    if mode & 0o022:
        return f"mode {mode:04o} lets other accounts replace it (chmod go-w)"
    return None


def read_regular_file(path: str | Path, max_bytes: int,
                      judge: Callable[[os.stat_result], str | None] = tampering) -> bytes:
    """The bytes of the regular file at ``path``, at most ``max_bytes``, refused (ConfigurationError
    naming the path) if it is not one or ``judge`` (by default :func:`tampering`) gives a reason on
    the status of the file opened. Anything but a regular file is refused before it is opened (a
    device may act on being opened: a watchdog arms), and what is opened must be what was looked
    at; opened without blocking, for a FIFO put there in between."""
    field = os.fspath(path)
    try:
        looked_at = os.stat(path)
        if not stat.S_ISREG(looked_at.st_mode):
            raise ConfigurationError(field, "not a regular file")
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC | os.O_NOCTTY)
        try:
            data = _judged_read(fd, field, looked_at, max_bytes, judge)
        finally:
            os.close(fd)
    except ConfigurationError:
        raise
    except OSError as exc:
        raise ConfigurationError(field, exc.strerror or str(exc)) from None
    except ValueError as exc:  # a NUL in the path
        raise ConfigurationError(field, str(exc)) from None
    return data


def _judged_read(fd: int, field: str, looked_at: os.stat_result, max_bytes: int,
                 judge: Callable[[os.stat_result], str | None]) -> bytes:
    status = os.fstat(fd)
    if (status.st_dev, status.st_ino) != (looked_at.st_dev, looked_at.st_ino) or not stat.S_ISREG(status.st_mode):
        raise ConfigurationError(field, "replaced while it was opened")
    reason = judge(status)
    if reason is not None:
        raise ConfigurationError(field, reason)
    if status.st_size > max_bytes:
        raise ConfigurationError(field, f"{status.st_size} bytes: larger than {max_bytes} bytes")
    with os.fdopen(os.dup(fd), "rb") as f:  # reads it all (a bare os.read may read part)
        data = f.read(max_bytes + 1)
    if len(data) > max_bytes:  # it grew since
        raise ConfigurationError(field, f"larger than {max_bytes} bytes")
    return data
