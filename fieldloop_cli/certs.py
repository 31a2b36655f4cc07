"""`fieldloop certs new` (thin CLI over protocol.bench_certs), and the `--certs` and
`--zenoh-config` options of every command that opens a Zenoh session (docs/security.md,
"Authenticated supervisory traffic")."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Sequence

import click

if TYPE_CHECKING:
    from runtime.zenoh_link import ZenohSettings

# protocol.bench_identity.ROLES, not imported: the protocol package loads cantools, which --help does not need.
_ROLES = ("operator", "runtime", "plant")


def zenoh_options(role: str):
    """``--zenoh-config FILE`` and ``--certs DIR`` for a command whose session is ``role``."""
    def decorate(fn):
        fn = click.option("--certs", "certs_dir", type=click.Path(file_okay=False, exists=True, path_type=Path),
                          default=None,
                          help=f"Bench certificates (fieldloop certs new): mutual TLS as the {role} and Zenoh "
                               "access control; tcp/ endpoints are taken as tls/.")(fn)
        return click.option("--zenoh-config", "zenoh_config",
                            type=click.Path(dir_okay=False, exists=True, path_type=Path), default=None,
                            help="Zenoh configuration file (JSON5) for this command's session (TLS, access "
                                 "control, ...); its endpoints are this command's.")(fn)
    return decorate


def zenoh_settings(zenoh_config: Path | None, certs_dir: Path | None,
                   operators: Sequence[str] = ()) -> ZenohSettings:
    """The session settings the options give (``operators``: --allow-operator names, if any)."""
    if zenoh_config is not None and certs_dir is not None:
        raise click.UsageError("give --certs or --zenoh-config, not both")
    from runtime.zenoh_link import ZenohConfigError, ZenohSettings

    try:
        return ZenohSettings(certs=certs_dir, config_file=zenoh_config, operators=tuple(operators) or None)
    except ZenohConfigError as exc:
        raise click.UsageError(str(exc)) from exc


@click.group()
def certs() -> None:
    """Bench TLS identities for Zenoh: a CA and a key and certificate per role (--certs DIR)."""


@certs.command("new")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Directory for ca.pem and ROLE.pem, ROLE.key (created if missing).")
@click.option("--roles", default=",".join(_ROLES), show_default=True,
              help="Comma-separated roles to issue (the certificate's common name is fieldloop-ROLE).")
@click.option("--host", "hosts", multiple=True, default=("127.0.0.1", "localhost"), show_default=True,
              help="An IP address or DNS name the certificates are valid for (repeatable; a peer checks the name "
                   "it dials).")
@click.option("--days", type=click.IntRange(1, 3650), default=365, show_default=True, help="Validity, days.")
@click.option("--ca-key", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Keep the CA's private key in this file (mode 0600), outside --out: whoever holds it can issue "
                   "any identity. Default: not kept, so a new role takes a new bench.")
def certs_new(out_dir, roles, hosts, days, ca_key) -> None:
    """Write a bench CA's certificate (ca.pem) and, per role, ROLE.pem and ROLE.key (mode 0600);
    the CA's key only where --ca-key says. Never overwrites a file."""
    from protocol.bench_certs import CertificateError, new_bench_certs

    wanted = [r.strip() for r in roles.split(",") if r.strip()]
    try:
        written = new_bench_certs(out_dir, wanted, hosts, days, ca_key)
    except CertificateError as exc:
        raise click.ClickException(str(exc)) from exc
    click.echo(f"wrote {', '.join(str(p) for p in written)} (common names "
               f"{', '.join('fieldloop-' + r for r in dict.fromkeys(wanted))}); copy ca.pem and each role's "
               f"ROLE.pem and ROLE.key to the host of that role, the key kept mode 0600 (fieldloop refuses a key "
               f"the group or others may read)")
