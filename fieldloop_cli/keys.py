"""Signed coefficient files: `fieldloop keys new`, `fieldloop sign`, `fieldloop verify`
(thin CLI over protocol.signing; docs/security.md)."""

from __future__ import annotations

import os
from pathlib import Path

import click

from protocol.errors import ConfigurationError

_existing_file = click.Path(dir_okay=False, exists=True, path_type=Path)


@click.group()
def keys() -> None:
    """Ed25519 key pairs that sign coefficient files (fieldloop sign, verify, --trusted-keys)."""


@keys.command("new")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Directory for NAME.key and NAME.pub (created if missing).")
@click.option("--name", default="fieldloop", show_default=True, help="File name stem of the pair.")
def keys_new(out_dir, name) -> None:
    """Write a new key pair: NAME.key (private, mode 0600: keep it off the runtime) and
    NAME.pub (copy it into the runtime's --trusted-keys directory). Never overwrites a key."""
    from protocol.signing import generate_keypair, load_public_key

    try:
        key_path, pub_path = generate_keypair(out_dir, name)
        key = load_public_key(pub_path)
    except ConfigurationError as exc:
        raise click.ClickException(str(exc)) from exc
    click.echo(f"wrote {key_path} (private) and {pub_path} (public); key id {key.key_id}")


@click.command()
@click.argument("coeff_file", type=_existing_file)
@click.option("--key", "key_path", required=True, type=_existing_file, help="Private key (NAME.key).")
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Signed file [default: COEFF_FILE, in place].")
def sign(coeff_file, key_path, output) -> None:
    """Sign a sealed coefficient file; its content and sha256 stay as they are. A file the
    loader refuses (without a DBC) or whose sha256 is stale is not signed."""
    from protocol.coefficients import dump_coefficients, read_coefficient_document
    from protocol.signing import sign_document

    out = output or coeff_file
    # Written beside the target and renamed over it: signing in place never leaves half a file.
    partial = out.with_name(f".{out.name}.signing")
    try:
        signed = sign_document(read_coefficient_document(coeff_file), key_path)
        # accept_marginal: a signature vouches for the content; loading a marginal controller
        # still needs the override at the runtime.
        dump_coefficients(signed, partial, accept_marginal=True)
        os.replace(partial, out)
    except (ConfigurationError, OSError) as exc:
        partial.unlink(missing_ok=True)
        raise click.ClickException(f"{coeff_file}: not signed: {exc}") from exc
    click.echo(f"signed {out} with key {signed['signature']['key_id']} (sha256 {signed['sha256'][:16]}...)")


@click.command()
@click.argument("coeff_file", type=_existing_file)
@click.option("--trusted-keys", "trusted_dir", required=True,
              type=click.Path(file_okay=False, exists=True, path_type=Path),
              help="Directory of trusted public keys (*.pub).")
def verify(coeff_file, trusted_dir) -> None:
    """Check that COEFF_FILE is signed by a trusted key: exit 0 printing the key id if it is
    intact (sha256) and so signed, exit 1 naming why not (unsigned, untrusted, tampered, ...)."""
    from protocol.coefficients import CoefficientError, check_seal, read_coefficient_document
    from protocol.signing import TrustedKeys

    try:
        trusted = TrustedKeys.load(trusted_dir)
        document = read_coefficient_document(coeff_file)
        if not isinstance(document, dict):
            raise CoefficientError("$", f"must be an object, got {type(document).__name__}")
        check_seal(document)
        signer = trusted.verify(document)
    except ConfigurationError as exc:
        raise click.ClickException(f"{coeff_file}: {exc}") from exc
    name = next(k.name for k in trusted.keys if k.key_id == signer)
    click.echo(f"{coeff_file}: signed by trusted key {signer} ({name})")
