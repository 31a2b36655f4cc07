"""Operating a running runtime over Zenoh: deploy, status, commands (thin CLI over remote.py)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from fieldloop_cli.certs import zenoh_options, zenoh_settings
from runtime.commands import CommandError, from_json

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"

_bench = click.option("--bench", default="default", show_default=True, help="Bench name (Zenoh key chunk).")
_connect = click.option("--connect", "endpoints", multiple=True, default=[DEFAULT_ENDPOINT], show_default=True,
                        help="Zenoh endpoint of the runtime (repeatable).")
_timeout = click.option("--timeout", "timeout_s", type=click.FloatRange(min=0, min_open=True), default=10.0,
                        show_default=True, help="Seconds to wait for the answer.")
_zenoh = zenoh_options("operator")


def _client(bench, endpoints, timeout_s, zenoh_config, certs_dir):
    from fieldloop.remote import RuntimeClient

    settings = zenoh_settings(zenoh_config, certs_dir)
    return RuntimeClient(bench, connect=list(endpoints), timeout_s=timeout_s, settings=settings)


def _answer(answer: dict) -> None:
    click.echo(json.dumps(answer, indent=2))
    if not answer.get("accepted", True):
        sys.exit(1)


@click.command()
@click.argument("coeff_file", type=click.Path(dir_okay=False, exists=True, path_type=Path))
@click.option("--name", default=None, help="Controller name in the runtime [default: the file's metadata.method].")
@click.option("--no-activate", is_flag=True, help="Stage only; select it later with a command.")
@click.option("--expect-sha256", default=None, help="Refuse unless the file hashes to this.")
@click.option("--trusted-keys", "trusted_dir", type=click.Path(file_okay=False, exists=True, path_type=Path),
              default=None, help="Send only a file signed by a key in DIR (*.pub), checked here first.")
@_bench
@_connect
@_timeout
@_zenoh
def deploy(coeff_file, name, no_activate, expect_sha256, trusted_dir, bench, endpoints, timeout_s, zenoh_config,
           certs_dir) -> None:
    """Deploy a coefficient file into a running loop; exit 1 if the runtime refuses it.

    The runtime validates it with the same loader as a file on disk and switches bumplessly at
    a cycle boundary; the answer names that cycle, or the loader's reason. With
    --trusted-keys the file is verified (signature and loader, without a DBC) before it is
    sent, so a refusal shows here and nothing reaches the runtime."""
    from fieldloop.remote import RemoteError

    data = coeff_file if trusted_dir is None else _verified_bytes(coeff_file, trusted_dir)
    try:
        with _client(bench, endpoints, timeout_s, zenoh_config, certs_dir) as client:
            answer = client.deploy(data, name=name, activate=not no_activate, sha256=expect_sha256)
    except RemoteError as exc:
        raise click.ClickException(str(exc)) from exc
    _answer(answer)


def _verified_bytes(coeff_file: Path, trusted_dir: Path) -> bytes:
    """The file's bytes once they pass the loader with the trusted keys; exactly those bytes
    are sent (the file is read once, so what was verified is what goes)."""
    from protocol.coefficients import MAX_FILE_BYTES, parse_coefficient_bytes
    from protocol.errors import ConfigurationError
    from protocol.signing import TrustedKeys
    from protocol.strict_json import StrictJsonError, read_bounded

    try:
        trusted = TrustedKeys.load(trusted_dir)
    except ConfigurationError as exc:
        raise click.BadParameter(str(exc), param_hint="--trusted-keys") from exc
    try:
        data = read_bounded(coeff_file, MAX_FILE_BYTES)
        parse_coefficient_bytes(data, source=str(coeff_file), trusted=trusted)
    except (StrictJsonError, ConfigurationError) as exc:
        raise click.ClickException(f"{coeff_file}: not sent: {exc}") from exc
    return data


@click.command()
@_bench
@_connect
@_timeout
@_zenoh
def status(bench, endpoints, timeout_s, zenoh_config, certs_dir) -> None:
    """The running configuration: controllers and hashes, loop modes and faults, setpoints."""
    from fieldloop.remote import RemoteError

    try:
        with _client(bench, endpoints, timeout_s, zenoh_config, certs_dir) as client:
            click.echo(json.dumps(client.status(), indent=2))
    except RemoteError as exc:
        raise click.ClickException(str(exc)) from exc


@click.command()
@click.argument("command_json")
@_bench
@_connect
@_timeout
@_zenoh
def command(command_json, bench, endpoints, timeout_s, zenoh_config, certs_dir) -> None:
    """Send one operator command and print the runtime's answer; exit 1 if refused. COMMAND_JSON
    is for example '{"op": "set_mode", "loop": "FiringRate", "mode": "MANUAL"}' or '{"op": "rollback"}'."""
    from fieldloop.remote import RemoteError

    try:
        parsed = from_json(command_json)
    except CommandError as exc:
        raise click.BadParameter(str(exc), param_hint="COMMAND_JSON") from exc
    try:
        with _client(bench, endpoints, timeout_s, zenoh_config, certs_dir) as client:
            answer = client.command(parsed)
    except RemoteError as exc:
        raise click.ClickException(str(exc)) from exc
    _answer(answer)
