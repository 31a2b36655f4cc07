"""Operating a running runtime over Zenoh: deploy, status, commands (thin CLI over remote.py)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from runtime.commands import CommandError, from_json

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"

_bench = click.option("--bench", default="default", show_default=True, help="Bench name (Zenoh key chunk).")
_connect = click.option("--connect", "endpoints", multiple=True, default=[DEFAULT_ENDPOINT], show_default=True,
                        help="Zenoh endpoint of the runtime (repeatable).")
_timeout = click.option("--timeout", "timeout_s", type=click.FloatRange(min=0, min_open=True), default=10.0,
                        show_default=True, help="Seconds to wait for the answer.")


def _client(bench, endpoints, timeout_s):
    from fieldloop.remote import RuntimeClient

    return RuntimeClient(bench, connect=list(endpoints), timeout_s=timeout_s)


def _answer(answer: dict) -> None:
    click.echo(json.dumps(answer, indent=2))
    if not answer.get("accepted", True):
        sys.exit(1)


@click.command()
@click.argument("coeff_file", type=click.Path(dir_okay=False, exists=True, path_type=Path))
@click.option("--name", default=None, help="Controller name in the runtime [default: the file's metadata.method].")
@click.option("--no-activate", is_flag=True, help="Stage only; select it later with a command.")
@click.option("--expect-sha256", default=None, help="Refuse unless the file hashes to this.")
@_bench
@_connect
@_timeout
def deploy(coeff_file, name, no_activate, expect_sha256, bench, endpoints, timeout_s) -> None:
    """Deploy a coefficient file into a running loop; exit 1 if the runtime refuses it.

    The runtime validates it with the same loader as a file on disk and switches bumplessly at
    a cycle boundary; the answer names that cycle, or the loader's reason."""
    from fieldloop.remote import RemoteError

    try:
        with _client(bench, endpoints, timeout_s) as client:
            answer = client.deploy(coeff_file, name=name, activate=not no_activate, sha256=expect_sha256)
    except RemoteError as exc:
        raise click.ClickException(str(exc)) from exc
    _answer(answer)


@click.command()
@_bench
@_connect
@_timeout
def status(bench, endpoints, timeout_s) -> None:
    """The running configuration: controllers and hashes, loop modes and faults, setpoints."""
    from fieldloop.remote import RemoteError

    try:
        with _client(bench, endpoints, timeout_s) as client:
            click.echo(json.dumps(client.status(), indent=2))
    except RemoteError as exc:
        raise click.ClickException(str(exc)) from exc


@click.command()
@click.argument("command_json")
@_bench
@_connect
@_timeout
def command(command_json, bench, endpoints, timeout_s) -> None:
    """Send one operator command, e.g. '{"op": "set_mode", "loop": "FiringRate", "mode": "MANUAL"}'
    or '{"op": "rollback"}'; exit 1 if refused."""
    from fieldloop.remote import RemoteError

    try:
        parsed = from_json(command_json)
    except CommandError as exc:
        raise click.BadParameter(str(exc), param_hint="COMMAND_JSON") from exc
    try:
        with _client(bench, endpoints, timeout_s) as client:
            answer = client.command(parsed)
    except RemoteError as exc:
        raise click.ClickException(str(exc)) from exc
    _answer(answer)
