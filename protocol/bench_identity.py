"""Where a bench's TLS identities live and what they are called, without the certificate
library (the runtime's Zenoh link needs only this, and cryptography costs start-up time):
the roles, their certificate common names (``fieldloop-<role>``: Zenoh's access control names a
peer by it) and the files of each role in a certificate directory (protocol.bench_certs makes
them)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from protocol.errors import ConfigurationError

ROLES = ("operator", "runtime", "plant")
CN_PREFIX = "fieldloop-"


class CertificateError(ConfigurationError):
    """A certificate directory or request is refused; ``field`` names the file or option."""


@dataclass(frozen=True)
class RoleFiles:
    """Where one role's TLS identity lives, and the CA that vouches for it."""

    role: str
    ca: Path
    certificate: Path
    key: Path

    @property
    def common_name(self) -> str:
        return common_name(self.role)


def common_name(role: str) -> str:
    """The certificate common name of ``role`` (``operator`` -> ``fieldloop-operator``)."""
    check_role(role)
    return CN_PREFIX + role


def role_files(directory: str | Path, role: str) -> RoleFiles:
    """The paths of ``role``'s identity in ``directory`` (not checked: see :func:`existing_role_files`)."""
    check_role(role)
    root = Path(directory)
    return RoleFiles(role, root / "ca.pem", root / f"{role}.pem", root / f"{role}.key")


def existing_role_files(directory: str | Path, role: str) -> RoleFiles:
    """:func:`role_files`, each of them an existing file (else one line naming the missing one);
    who may read or change them is judged where they are read (runtime.zenoh_link.secure_config)."""
    files = role_files(directory, role)
    for path in (files.ca, files.certificate, files.key):
        if not path.is_file():
            raise CertificateError(str(path), f"missing: no {role} identity in {directory} (a bench's identities "
                                              f"are issued together: fieldloop certs new --out NEW_DIR, and every "
                                              f"host takes its files from NEW_DIR)")
    return files


def check_role(role: str) -> None:
    """CertificateError unless ``role`` is one of :data:`ROLES`."""
    if role not in ROLES:
        raise CertificateError("role", f"{role!r}: expected one of {', '.join(ROLES)}")
