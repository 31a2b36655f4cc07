"""The runtime's supervisory link over Zenoh: commands, deployments, status, events.

Zenoh runs in peer mode with multicast and gossip scouting off and explicit endpoints
(``tcp/127.0.0.1:PORT`` on a bench in one host; the hosts' addresses across machines).
Every request is a Zenoh query answered with JSON (key expressions in protocol/keys.py):

- ``command``: a runtime.commands JSON command -> ``Result.as_dict()``;
- ``deploy``: the coefficient file's bytes, parameters ``name`` (default: the file's
  metadata.method), ``activate`` (default true) and optionally ``sha256`` (the hash the
  sender expects). The file is parsed and validated *here*, on Zenoh's thread, with the
  same loader as a file on disk, and its kernel is built here too; only a valid, ready
  controller is handed to the cycle thread, which installs it at the next boundary. A
  rejected file never reaches the loop, so it cannot disturb it;
- ``status``: the supervisor's snapshot, taken at a cycle boundary (consistent).

Queries wait for the cycle thread (at most ``reply_timeout_s``); a loop that is not running
answers "timeout", never blocks a caller forever.
"""

from __future__ import annotations

import json
from typing import Any, Callable, Sequence

import zenoh

from protocol import keys
from protocol.coefficients import CoefficientError, parse_coefficients
from protocol.strict_json import StrictJsonError, parse_strict_json
from runtime.commands import CommandError, Refusal, Result, from_json
from runtime.kernels import make_kernel
from runtime.supervisor import Deployment, Event, StatusQuery, Supervisor


def peer_config(listen: Sequence[str] = (), connect: Sequence[str] = ()) -> zenoh.Config:
    """A peer with scouting off and only the given endpoints (``tcp/host:port``)."""
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", "false")
    config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return config


class ZenohLink:
    """Serves one supervisor on one Zenoh session. ``close()`` undeclares everything."""

    def __init__(self, supervisor: Supervisor, db, bench: str, listen: Sequence[str] = (),
                 connect: Sequence[str] = (), reply_timeout_s: float = 5.0,
                 on_accepted: Callable[[bytes], None] | None = None):
        """``on_accepted(data)``: called with the bytes of every deployment the loop accepted
        (e.g. to persist it for a restart)."""
        self._sup, self._db, self._bench = supervisor, db, bench
        self._on_accepted = on_accepted
        self._timeout = reply_timeout_s
        self.session = zenoh.open(peer_config(listen, connect))
        self._declared = [
            self.session.declare_queryable(keys.command_key(bench), self._on_command),
            self.session.declare_queryable(keys.deploy_key(bench), self._on_deploy),
            self.session.declare_queryable(keys.status_key(bench), self._on_status),
        ]
        self._events = self.session.declare_publisher(keys.events_key(bench))
        self._token = self.session.liveliness().declare_token(keys.alive_key(bench, keys.RUNTIME_NODE))
        self.rejected = 0  # deployments refused before reaching the loop

    def publish_event(self, event: Event) -> None:
        """An event sink for the supervisor (called on the cycle thread: events are rare)."""
        self._events.put(json.dumps(event.as_dict()))

    def close(self) -> None:
        self._token.undeclare()
        for entity in self._declared:
            entity.undeclare()
        self._events.undeclare()
        self.session.close()

    # --- handlers (Zenoh's threads) -------------------------------------------------------

    def _on_command(self, query: zenoh.Query) -> None:
        try:
            command = from_json(_payload(query))
        except CommandError as exc:
            self._reply(query, Result(False, self._sup.cycle, str(exc), Refusal.MALFORMED).as_dict())
            return
        self._reply(query, self._wait(self._sup.submit(command, origin="zenoh")))

    def _on_status(self, query: zenoh.Query) -> None:
        self._reply(query, self._wait(self._sup.submit(StatusQuery(), origin="zenoh")))

    def _on_deploy(self, query: zenoh.Query) -> None:
        params = query.parameters
        name = params.get("name")
        activate = params.get("activate", "true").lower() != "false"
        expected = params.get("sha256")
        try:
            document = parse_strict_json(_payload(query))
            coeffs = parse_coefficients(document, db=self._db, source=f"zenoh deploy {name or ''}".strip())
            if expected and expected != coeffs.sha256:
                raise CoefficientError("$.sha256", f"file hashes to {coeffs.sha256[:12]}..., sender expected "
                                                   f"{expected[:12]}...")
            self._sup.check_deployable(name or "deployment", coeffs)
            kernel = make_kernel(coeffs)
        except StrictJsonError as exc:
            self._reject(query, name, CoefficientError("$", str(exc)))
            return
        except (CoefficientError, ValueError) as exc:
            self._reject(query, name, exc)
            return
        deployment = Deployment(name or str(coeffs.metadata["method"]), coeffs, kernel, activate)
        answer = self._wait(self._sup.submit(deployment, origin="zenoh"))
        if answer.get("accepted") and self._on_accepted is not None:
            self._on_accepted(_payload(query))
        self._reply(query, answer)

    def _reject(self, query: zenoh.Query, name: str | None, exc: Exception) -> None:
        self.rejected += 1
        result = Result(False, self._sup.cycle, str(exc), Refusal.REJECTED_FILE)
        self._reply(query, result.as_dict())

    def _wait(self, future) -> dict[str, Any]:
        try:
            answer = future.result(timeout=self._timeout)
        except TimeoutError:
            return {"accepted": False, "reason": f"timeout: no cycle boundary within {self._timeout} s",
                    "refusal": "TIMEOUT"}
        return answer.as_dict() if isinstance(answer, Result) else answer

    def _reply(self, query: zenoh.Query, body: dict[str, Any]) -> None:
        query.reply(query.key_expr, json.dumps(body))


def _payload(query: zenoh.Query) -> bytes:
    return query.payload.to_bytes() if query.payload is not None else b""
