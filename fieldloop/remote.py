"""Client side of the runtime's Zenoh link: what `fieldloop deploy` and the tests call.

Every request carries who sends it: the operator's name in its attachment and this session's
id in its source info, so the runtime can look the sender's certificate up on the TLS link it
came over (runtime.zenoh_link.ZenohLink._admit)."""

from __future__ import annotations

import itertools
import json
from pathlib import Path
from typing import Any, Sequence

import zenoh

from protocol import keys
from runtime.commands import Command, to_json
from runtime.zenoh_link import (
    DEFAULT_OPERATORS, PLAIN, ZenohConfigError, ZenohSettings, operator_attachment, zenoh_failure,
)


class RemoteError(RuntimeError):
    """No usable answer from the runtime (or no session to ask on); the text is one line."""


class RuntimeClient:
    """One Zenoh session talking to one bench's runtime, as one operator."""

    def __init__(self, bench: str, connect: Sequence[str], timeout_s: float = 10.0,
                 settings: ZenohSettings = PLAIN, operator: str = DEFAULT_OPERATORS[0]):
        """``settings``: the session's configuration (e.g. the bench's certificates);
        ``operator``: the name sent with each request (a runtime that checks names and has no
        certificate to go by takes this one)."""
        self.bench, self.timeout_s = bench, timeout_s
        self._connect = settings.endpoints(connect)
        self._settings = settings
        self._attachment = operator_attachment(operator)
        self._sequence = itertools.count(1)
        try:
            self.session = settings.open("operator", connect=connect)
        except (zenoh.ZError, ZenohConfigError) as exc:
            raise RemoteError(zenoh_failure(exc, self._connect)) from exc

    def close(self) -> None:
        self.session.close()

    def __enter__(self) -> RuntimeClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def deploy(self, data: bytes | Path, name: str | None = None, activate: bool = True,
               sha256: str | None = None) -> dict[str, Any]:
        """Send a coefficient file; the answer says accepted (with the cycle) or why not."""
        if isinstance(data, Path):
            data = data.read_bytes()
        params = [f"activate={'true' if activate else 'false'}"]
        if name:
            params.append(f"name={name}")
        if sha256:
            params.append(f"sha256={sha256}")
        return self._ask(f"{keys.deploy_key(self.bench)}?{';'.join(params)}", data)

    def command(self, command: Command) -> dict[str, Any]:
        return self._ask(keys.command_key(self.bench), to_json(command))

    def status(self) -> dict[str, Any]:
        return self._ask(keys.status_key(self.bench), None)

    def _ask(self, selector: str, payload: bytes | None) -> dict[str, Any]:
        source = zenoh.SourceInfo(self.session.id, next(self._sequence))
        try:
            replies = self.session.get(selector, payload=payload, timeout=self.timeout_s,
                                       attachment=self._attachment, source_info=source)
        except zenoh.ZError as exc:  # e.g. the session was closed under the caller
            raise RemoteError(zenoh_failure(exc, self._connect)) from exc
        for reply in replies:
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_bytes())
            raise RemoteError(f"{selector}: error reply {reply.err.payload.to_bytes()!r}")
        raise RemoteError(self._unanswered(selector))

    def _unanswered(self, selector: str) -> str:
        text = f"{selector}: no runtime answered within {self.timeout_s} s"
        if not self.session.info.peers_zid():
            return (f"{text}: not connected to {', '.join(self._connect)} (nothing listens there, or the TLS "
                    f"handshake failed: a runtime on certificates needs --certs of the same bench)")
        if self._settings != PLAIN:
            return f"{text}: a runtime whose access control does not admit this identity never answers it"
        return text
