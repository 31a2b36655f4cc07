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

Whoever opens a session or declares on one turns a failure into one line for the user with
:func:`zenoh_failure` (Zenoh's own text carries Rust source paths and debug wrappers).
"""

from __future__ import annotations

import json
import re
from typing import Any, Callable, Sequence

import zenoh

from protocol import keys
from protocol.coefficients import CoefficientError, parse_coefficients
from protocol.strict_json import StrictJsonError, parse_strict_json
from runtime.commands import CommandError, Refusal, Result, from_json
from runtime.kernels import make_kernel
from runtime.supervisor import Deployment, Event, StatusQuery, Supervisor


_HOST_PORT_PROTOCOLS = frozenset({"tcp", "udp", "tls", "quic", "ws"})
_MALFORMED = "malformed Zenoh endpoint '{endpoint}': expected tcp/HOST:PORT, PORT 1..65535 (e.g. tcp/127.0.0.1:7447)"


class EndpointError(ValueError):
    """A malformed endpoint, refused before Zenoh sees it (its text is the user's one line)."""


def check_endpoint(endpoint: str, listen: bool) -> None:
    """Raise :class:`EndpointError` unless ``endpoint`` is ``PROTOCOL/ADDRESS`` and, for the
    host-and-port protocols, ``HOST:PORT`` (port 0 only to listen on: any free port).

    Checked here because in peer mode Zenoh accepts a malformed connect endpoint without a
    word and then never connects: a typo would look like a silent runtime."""
    protocol, slash, address = endpoint.partition("/")
    if protocol and slash and protocol not in _HOST_PORT_PROTOCOLS:
        return  # Zenoh checks the other protocols' addresses (and refuses unknown protocols)
    host, colon, port = re.split(r"[?#]", address, maxsplit=1)[0].rpartition(":")
    lowest = 0 if listen else 1
    if not (protocol and slash and colon and host and port.isdigit() and lowest <= int(port) <= 65535):
        raise EndpointError(_MALFORMED.format(endpoint=endpoint))


def peer_config(listen: Sequence[str] = (), connect: Sequence[str] = ()) -> zenoh.Config:
    """A peer with scouting off and only the given endpoints (``tcp/host:port``); raises
    :class:`EndpointError` on a malformed one."""
    for endpoint in listen:
        check_endpoint(endpoint, listen=True)
    for endpoint in connect:
        check_endpoint(endpoint, listen=False)
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", "false")
    config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return config


# Zenoh's messages (zenoh 1.x, as raised by zenoh.open and config.insert_json5) -> one line.
# {endpoint}: the endpoint the message names, else the suspects among those given; {host}:
# its PROTOCOL/HOST part; {address}: its HOST.
_LISTENER = r"listener bound to (?P<endpoint>\S+?):\s.*"
_KNOWN = tuple((re.compile(pattern), line) for pattern, line in (
    (_LISTENER + "Address already in use",
     "cannot listen on {endpoint}: the port is in use (another runtime or bench?); pick another with "
     "--zenoh {host}:PORT"),
    (_LISTENER + "Cannot assign requested address",
     "cannot listen on {endpoint}: {address} is not an address of this machine; listen on one of its own "
     "(tcp/127.0.0.1:PORT for a bench on one host)"),
    (_LISTENER + "Permission denied",
     "cannot listen on {endpoint}: permission denied (ports below 1024 need privileges); pick a port above 1024"),
    (r"Endpoints must be of the form .*?: (?P<endpoint>\S*)$", _MALFORMED),
    ("invalid socket address|invalid port value|Endpoints must be of the form", _MALFORMED),
    (r"Unicast not supported for (?P<protocol>\S+) protocol",
     "unsupported Zenoh protocol '{protocol}' in {endpoint}: expected tcp/HOST:PORT (e.g. tcp/127.0.0.1:7447)"),
    ("(?P<protocol>TLS)", "cannot use {endpoint}: TLS needs certificates in the Zenoh configuration, which fieldloop does "
            "not set; use tcp/HOST:PORT"),
    ("failed to lookup address information",
     "cannot resolve the host of {endpoint}: check its spelling, or give an IP address (tcp/127.0.0.1:PORT)"),
))
_SOURCE_LOCATION = re.compile(r"\s*\bat \S*\.rs:\d+(?::\d+)?\.?")  # " at /root/.cargo/.../tcp.rs:61."
_DEBUG_WRAPPER = re.compile(r'\w+\((?:Message \{ msg: )?"((?:[^"\\]|\\.)*)".*', re.S)  # Json5Err(..), Str(..)
_NOISE = re.compile(r"\s*\(os error \d+\)|\S*(?:/\.cargo/|src/)\S*")


def zenoh_failure(exc: BaseException, endpoints: Sequence[str]) -> str:
    """One line for a failed Zenoh open or declaration on ``endpoints``: what went wrong and
    what to do, e.g. ``cannot listen on tcp/127.0.0.1:7447: the port is in use (another
    runtime or bench?); pick another with --zenoh tcp/127.0.0.1:PORT``. An unknown failure
    gives Zenoh's first line, without source paths and Rust debug wrappers."""
    if isinstance(exc, EndpointError):
        return str(exc)
    text = _plain(str(exc))
    for pattern, line in _KNOWN:
        match = pattern.search(text)
        if match:
            fields = match.groupdict()
            endpoint = fields.get("endpoint") or ", ".join(_suspects(endpoints, fields.get("protocol")))
            host = endpoint.rpartition(":")[0]
            return line.format(endpoint=endpoint, host=host, address=host.partition("/")[2],
                               protocol=fields.get("protocol"))
    return f"Zenoh failed on {', '.join(endpoints) or 'no endpoint'}: {text}"


def _plain(text: str) -> str:
    """The first line of Zenoh's message, without source paths and Rust debug wrappers."""
    text = _SOURCE_LOCATION.sub("", text)
    wrapped = _DEBUG_WRAPPER.search(text)
    if wrapped:
        text = text[:wrapped.start()] + wrapped.group(1).replace('\\"', '"').replace("\\n", "\n")
        text = _SOURCE_LOCATION.sub("", text)
    lines = [line.strip() for line in _NOISE.sub("", text).splitlines() if line.strip()]
    return lines[0].rstrip(".") if lines else "no reason given"


def _suspects(endpoints: Sequence[str], protocol: str | None) -> list[str]:
    """The endpoints a message that names none is about: the malformed ones, else those of
    ``protocol``, else all."""
    malformed = []
    for endpoint in endpoints:
        try:
            check_endpoint(endpoint, listen=True)
        except EndpointError:
            malformed.append(endpoint)
    of_protocol = [e for e in endpoints if protocol and e.lower().startswith(protocol.lower() + "/")]
    return malformed or of_protocol or list(endpoints) or ["(no endpoint)"]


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
        try:
            self._declared = [
                self.session.declare_queryable(keys.command_key(bench), self._on_command),
                self.session.declare_queryable(keys.deploy_key(bench), self._on_deploy),
                self.session.declare_queryable(keys.status_key(bench), self._on_status),
            ]
            self._events = self.session.declare_publisher(keys.events_key(bench))
            self._token = self.session.liveliness().declare_token(keys.alive_key(bench, keys.RUNTIME_NODE))
        except BaseException:
            self.session.close()  # its listener would hold the port until the process exits
            raise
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
