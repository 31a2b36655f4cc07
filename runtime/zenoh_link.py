"""The runtime's supervisory link over Zenoh: commands, deployments, status, events.

Zenoh runs in peer mode with multicast and gossip scouting off and explicit endpoints
(``tcp/127.0.0.1:PORT`` on a bench in one host; the hosts' addresses across machines).
Every request is a Zenoh query answered with JSON (key expressions in protocol/keys.py):

- ``command``: a runtime.commands JSON command -> ``Result.as_dict()``;
- ``deploy``: the coefficient file's bytes, parameters ``name`` (default: the file's
  metadata.method), ``activate`` (default true) and optionally ``sha256`` (the hash the
  sender expects). The file is parsed and validated *here*, on Zenoh's thread, with the
  same loader and limits as a file on disk (with trusted keys: its signature too), and its
  kernel and slot are built here too
  (:meth:`~runtime.supervisor.Supervisor.prepare_deployment`); only a ready slot is handed to
  the cycle thread, which swaps it in at the next boundary. A rejected file never reaches
  the loop, so it cannot disturb it;
- ``status``: the supervisor's snapshot, taken at a cycle boundary (consistent).

Queries wait for the cycle thread (at most ``reply_timeout_s``); a loop that is not running
answers "timeout", never blocks a caller forever. A request that timed out is withdrawn before
it is answered: "TIMEOUT" always means it was never applied (a request the cycle had already
taken is waited for: its answer is bounded work away). With a ``durable`` hook, a command or
deployment is answered once the persisted state includes its effect (``"persisted"``).

Whoever opens a session or declares on one turns a failure into one line for the user with
:func:`zenoh_failure` (Zenoh's own text carries Rust source paths and debug wrappers).

A session's configuration comes from :class:`ZenohSettings`: fieldloop's plain peer
(:func:`peer_config`), a bench's certificates (:func:`secure_config`: mutual TLS and Zenoh's
access control, which drops what a role may not send before any application sees it) or a
Zenoh configuration file (:func:`load_config`). With settings that name operators, the link
also checks who sent each request itself (:meth:`ZenohLink._admit`): the certificate of the
querier's TLS link, or the operator name its attachment claims; others are refused, counted
(``refused``) and logged as ``refused`` events.
"""

from __future__ import annotations

import collections
import concurrent.futures
import json
import os
import re
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import zenoh

from protocol import keys
from protocol.bench_identity import ROLES, common_name, existing_role_files
from protocol.coefficients import CoefficientError, SignatureVerifier, parse_coefficient_bytes
from protocol.errors import ConfigurationError
from protocol.key_files import read_private_key, read_regular_file, tampering
from protocol.strict_json import nesting_depth
from runtime.commands import CommandError, Refusal, Result, from_json
from runtime.kernels import make_kernel
from runtime.supervisor import Deployment, Event, StatusQuery, Supervisor
from runtime.telemetry import telemetry_key
from runtime.zenoh_files import MAX_FILE_BYTES, inline_base64, inline_named_files

# A request the cycle thread took just as its submitter gave up: its answer comes within the
# same boundary (bounded work), so this is only ever reached if the cycle thread died.
_TAKEN_WAIT_S = 10.0
MAX_QUEUED_EVENTS = 4096  # events waiting for the publishing thread: far more than a burst of switches


_HOST_PORT_PROTOCOLS = frozenset({"tcp", "udp", "tls", "quic", "ws"})
# Words of the '#' settings an endpoint may not carry (Zenoh 1.x's TLS keys, certificates and checks).
_OWN_TLS_SETTINGS = ("private_key", "certificate", "_file", "enable_mtls", "verify_name")
_MALFORMED = "malformed Zenoh endpoint '{endpoint}': expected tcp/HOST:PORT, PORT 1..65535 (e.g. tcp/127.0.0.1:7447)"


class ZenohConfigError(ValueError):
    """A Zenoh configuration refused before Zenoh opens a session (its text is the user's one line)."""


class EndpointError(ZenohConfigError):
    """A malformed endpoint, refused before Zenoh sees it (its text is the user's one line)."""


def check_endpoint(endpoint: str, listen: bool) -> None:
    """Raise :class:`EndpointError` unless ``endpoint`` is ``PROTOCOL/ADDRESS`` and, for the
    host-and-port protocols, ``HOST:PORT`` (port 0 only to listen on: any free port).

    Checked here because in peer mode Zenoh accepts a malformed connect endpoint without a
    word and then never connects: a typo would look like a silent runtime."""
    settings = endpoint.partition("#")[2].lower()
    if any(word in settings for word in _OWN_TLS_SETTINGS):
        # An endpoint's own settings override the session's TLS section: its files would be read
        # unchecked, and mutual TLS or the name check could be turned off for one link.
        raise EndpointError(f"Zenoh endpoint '{endpoint}' sets TLS keys, certificates or checks of its own: give "
                            f"them with --certs or in --zenoh-config, where fieldloop checks them")
    protocol, slash, address = endpoint.partition("/")
    if protocol and slash and protocol not in _HOST_PORT_PROTOCOLS:
        return  # Zenoh checks the other protocols' addresses (and refuses unknown protocols)
    host, colon, port = re.split(r"[?#]", address, maxsplit=1)[0].rpartition(":")
    lowest = 0 if listen else 1
    if not (protocol and slash and colon and host and port.isdigit() and lowest <= int(port) <= 65535):
        raise EndpointError(_MALFORMED.format(endpoint=endpoint))


def _check_endpoints(listen: Sequence[str], connect: Sequence[str]) -> None:
    for endpoint in listen:
        check_endpoint(endpoint, listen=True)
    for endpoint in connect:
        check_endpoint(endpoint, listen=False)


def peer_config(listen: Sequence[str] = (), connect: Sequence[str] = ()) -> zenoh.Config:
    """A peer with scouting off and only the given endpoints (``tcp/host:port``), which stamps
    what it puts (Zenoh's timestamping: the frame-age check reads the stamps); raises
    :class:`EndpointError` on a malformed one."""
    _check_endpoints(listen, connect)
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", "false")
    config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    config.insert_json5("timestamping/enabled", "true")  # every sample put says when (runtime.zenoh_channel)
    return config


# --- configuration files ------------------------------------------------------------------

MAX_CONFIG_BYTES = 256 * 1024  # a Zenoh configuration with a large ACL is a few KiB
MAX_CONFIG_DEPTH = 32  # arrays and objects; Zenoh's own configuration nests about 8 deep
_JSON5_AT = re.compile(r"-->\s*(\d+):(\d+)")
_JSON5_WHY = re.compile(r"^\s*=\s*(.+)$", re.M)


def load_config(path: str | Path) -> tuple[zenoh.Config, os.stat_result]:
    """The Zenoh configuration (JSON5 or JSON) in the file at ``path``, bounded in size and
    nesting before Zenoh parses it, and the status of the file it was read from (which judges a
    configuration holding a secret: runtime.zenoh_files); :class:`ZenohConfigError` in one line
    if it is refused. The files it names are still paths: :meth:`ZenohSettings.config` reads them in."""
    opened: list[os.stat_result] = []
    try:  # a regular file, opened without blocking: a FIFO given by mistake must not hang the command
        text = read_regular_file(path, MAX_CONFIG_BYTES, opened.append).decode("utf-8")
    except (ConfigurationError, UnicodeDecodeError) as exc:
        reason = exc.reason if isinstance(exc, ConfigurationError) else exc
        raise ZenohConfigError(f"{path}: not a Zenoh configuration: {reason}") from exc
    depth = nesting_depth(text)  # brackets in JSON5 comments count too: a bound, not a parse
    if depth > MAX_CONFIG_DEPTH:
        raise ZenohConfigError(f"{path}: not a Zenoh configuration: nested {depth} levels deep, more than "
                               f"{MAX_CONFIG_DEPTH}")
    try:
        return zenoh.Config.from_json5(text), opened[0]
    except zenoh.ZError as exc:
        raise ZenohConfigError(f"{path}: not a Zenoh configuration: {_json5_reason(str(exc))}") from exc


def _json5_reason(text: str) -> str:
    """Zenoh's parse error in one line: ``line L column C: why`` for a syntax error (its text is
    a multi-line caret picture), else its first line without Rust noise."""
    at, why = _JSON5_AT.search(text), _JSON5_WHY.search(text)
    if at and why:
        return f"line {at.group(1)} column {at.group(2)}: {why.group(1).strip()}"
    return _plain(text)


# --- mutual TLS and access control --------------------------------------------------------

def _any_bench(key: str) -> str:
    """``fieldloop/<bench>/...`` -> ``fieldloop/*/...``: a rule for every bench."""
    root, _, rest = key.partition("/")
    return f"{root}/*/{rest.partition('/')[2]}"


_PLANT_NODE = "plant"  # the key chunk runtime.zenoh_bus gives the DBC's Plant node
_REQUESTS = tuple(_any_bench(f("b")) for f in (keys.command_key, keys.deploy_key, keys.status_key))
_FEEDS = (_any_bench(keys.events_key("b")), _any_bench(telemetry_key("b")))
_RUNTIME_SIGNALS = _any_bench(keys.node_signals("b", keys.RUNTIME_NODE))  # events, telemetry, actuators
_PLANT_SIGNALS = _any_bench(keys.node_signals("b", _PLANT_NODE))  # sensors, feedback
_ALIVE = f"{keys.ROOT}/*/*/alive"

# What each role may send, as Zenoh's ACL names messages (zenoh 1.x access_control): a
# request is a ``query`` and its answer a ``reply``; a subscriber or queryable exists for the
# other side only once its declaration arrives. Everything else is denied.
SENDS: dict[str, tuple[tuple[tuple[str, ...], tuple[str, ...]], ...]] = {
    "operator": (
        (("query",), _REQUESTS),
        (("declare_subscriber",), _FEEDS),  # fieldloop monitor
        (("liveliness_query", "declare_liveliness_subscriber"), (_ALIVE,)),
    ),
    "runtime": (
        (("declare_queryable", "reply"), _REQUESTS),
        (("put",), (_RUNTIME_SIGNALS,)),
        (("declare_subscriber",), (_PLANT_SIGNALS,)),
        (("liveliness_token",), (_any_bench(keys.alive_key("b", keys.RUNTIME_NODE)),)),
    ),
    "plant": (
        (("put",), (_PLANT_SIGNALS,)),
        (("declare_subscriber",), (_RUNTIME_SIGNALS,)),
        (("liveliness_token",), (_any_bench(keys.alive_key("b", _PLANT_NODE)),)),
    ),
}
DEFAULT_OPERATORS = (common_name("operator"),)


def access_control(role: str, operators: Sequence[str] = DEFAULT_OPERATORS) -> dict[str, Any]:
    """Zenoh's ``access_control`` section for a ``role`` peer, default deny: from each peer it
    admits what that peer's role may send (:data:`SENDS`; a peer is known by its certificate's
    common name, an operator by one of ``operators``), and it sends that peer what ``role`` may."""
    if not operators:
        raise ZenohConfigError("no operator may send requests: give at least one operator name")
    common_name(role)  # an unknown role is refused here, naming the roles
    egress = [_rule(f"{role}-out-{i}", "egress", entry) for i, entry in enumerate(SENDS[role])]
    rules, subjects, policies = list(egress), [], []
    for peer in ROLES:
        ingress = [_rule(f"{peer}-in-{i}", "ingress", entry) for i, entry in enumerate(SENDS[peer])]
        names = list(dict.fromkeys(operators)) if peer == "operator" else [common_name(peer)]
        rules += ingress
        subjects.append({"id": peer, "cert_common_names": names})
        policies.append({"id": peer, "rules": [r["id"] for r in ingress + egress], "subjects": [peer]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def _rule(rule_id: str, flow: str, entry: tuple[tuple[str, ...], tuple[str, ...]]) -> dict[str, Any]:
    messages, key_exprs = entry
    return {"id": rule_id, "messages": list(messages), "flows": [flow], "permission": "allow",
            "key_exprs": list(key_exprs)}


def secure_config(role: str, cert_dir: str | Path, listen: Sequence[str] = (), connect: Sequence[str] = (),
                  operators: Sequence[str] = DEFAULT_OPERATORS) -> zenoh.Config:
    """A peer (:func:`peer_config`) on ``tls/`` endpoints only, with mutual TLS as ``role``
    (its certificate and key in ``cert_dir``, peers checked against the bench CA and the name
    they are dialled by), no shared memory and :func:`access_control`. Raises
    :class:`ZenohConfigError` for a missing file or a non-TLS endpoint."""
    for endpoint in (*listen, *connect):
        if not endpoint.startswith("tls/"):
            raise EndpointError(f"cannot secure Zenoh endpoint '{endpoint}': with certificates every endpoint "
                                f"is tls/HOST:PORT (e.g. tls/127.0.0.1:7447)")
    try:
        files = existing_role_files(cert_dir, role)
    except ValueError as exc:  # CertificateError: a missing file, or an unknown role
        raise ZenohConfigError(str(exc)) from exc
    try:  # inline, as read and judged here: Zenoh opens no file after the check (runtime.zenoh_files)
        ca = inline_base64(read_regular_file(files.ca, MAX_FILE_BYTES, tampering))
        identity = {"certificate_base64": inline_base64(read_regular_file(files.certificate, MAX_FILE_BYTES,
                                                                          tampering)),
                    "private_key_base64": inline_base64(read_private_key(files.key))}
    except ConfigurationError as exc:
        raise ZenohConfigError(str(exc)) from None
    config = peer_config(listen, connect)
    config.insert_json5("transport/link/tls", json.dumps({
        "root_ca_certificate_base64": ca, "enable_mtls": True, "verify_name_on_connect": True,
        # A peer both listens and connects: the same identity on either side of a link.
        **{f"{side}_{what}": value for side in ("listen", "connect") for what, value in identity.items()},
    }))
    # Payloads go through the authenticated link only, not through shared memory segments that
    # other processes of the host might map.
    config.insert_json5("transport/shared_memory/enabled", "false")
    config.insert_json5("access_control", json.dumps(access_control(role, operators)))
    return config


@dataclass(frozen=True)
class ZenohSettings:
    """Where a session's configuration comes from: fieldloop's plain peer (neither field), a
    bench's certificates (``certs``: :func:`secure_config` for the session's role; ``tcp/``
    endpoints are taken as ``tls/``) or a Zenoh configuration file (``config_file``: all of it
    but the endpoints, which the command gives). ``operators``: the names allowed to send
    requests to a runtime (None: :data:`DEFAULT_OPERATORS` with certificates or a file, and no
    check of its own on a plain peer)."""

    certs: Path | None = None
    config_file: Path | None = None
    operators: tuple[str, ...] | None = None

    def __post_init__(self):
        if self.certs is not None and self.config_file is not None:
            raise ZenohConfigError("give certificates or a Zenoh configuration file, not both")
        if self.operators is not None and not self.operators:
            raise ZenohConfigError("no operator may send requests: give at least one operator name")

    @property
    def secure(self) -> bool:
        """Mutual TLS with the bench's certificates: every peer is known by its certificate."""
        return self.certs is not None

    def allowed_operators(self) -> frozenset[str] | None:
        """Whom a runtime serves (None: whoever reaches it)."""
        if self.operators is not None:
            return frozenset(self.operators)
        return frozenset(DEFAULT_OPERATORS) if self.certs is not None or self.config_file is not None else None

    def endpoints(self, endpoints: Sequence[str]) -> list[str]:
        """``endpoints`` as the session uses them (``tcp/`` -> ``tls/`` with certificates)."""
        if not self.secure:
            return list(endpoints)
        return [f"tls/{e[4:]}" if e.startswith("tcp/") else e for e in endpoints]

    def config(self, role: str, listen: Sequence[str] = (), connect: Sequence[str] = ()) -> zenoh.Config:
        """The configuration of a ``role`` session on these endpoints; raises :class:`ZenohConfigError`."""
        listen, connect = self.endpoints(listen), self.endpoints(connect)
        if self.certs is not None:
            operators = self.operators or DEFAULT_OPERATORS
            return secure_config(role, self.certs, listen, connect, operators=operators)
        if self.config_file is None:
            return peer_config(listen, connect)
        _check_endpoints(listen, connect)
        config, status = load_config(self.config_file)
        try:
            inline_named_files(config, self.config_file, status)
        except ConfigurationError as exc:
            raise ZenohConfigError(f"{self.config_file}: {exc}") from None
        config.insert_json5("listen/endpoints", json.dumps(list(listen)))
        config.insert_json5("connect/endpoints", json.dumps(list(connect)))
        config.insert_json5("timestamping/enabled", "true")  # the frame-age check reads the stamps, as with peer_config
        return config

    def open(self, role: str, listen: Sequence[str] = (), connect: Sequence[str] = ()) -> zenoh.Session:
        """A ``role`` session on these endpoints; raises :class:`ZenohConfigError` or ``zenoh.ZError``
        (:func:`zenoh_failure` says either in one line)."""
        return zenoh.open(self.config(role, listen, connect))


PLAIN = ZenohSettings()
# Zenoh's messages (zenoh 1.x, as raised by zenoh.open and config.insert_json5) -> one line.
# {endpoint}: the endpoint the message names, else the suspects among those given; {host}:
# its PROTOCOL/HOST part; {address}: its HOST.
_LISTENER = r"listener bound to (?P<endpoint>\S+?):\s.*"
_TLS_LISTENER = r"(?:Can not|Cannot) create a new TLS listener on (?P<tls_at>\S+?:\d+)[.:]\s+"
_NO_CERTIFICATES = ("cannot use {endpoint}: TLS needs certificates: pass --certs DIR (made by fieldloop certs new) "
                    "or a --zenoh-config that sets transport.link.tls")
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
    (_TLS_LISTENER + r".*Address already in use",
     "cannot listen on {endpoint}: the port is in use (another runtime or bench?); pick another with "
     "--zenoh {host}:PORT"),
    (_TLS_LISTENER + "Missing (?:TLS private key|TLS certificate|root certificates)", _NO_CERTIFICATES),
    (_TLS_LISTENER + "(?P<reason>.+)", "cannot listen on {endpoint}: {reason}"),
    ("(?P<protocol>TLS)", _NO_CERTIFICATES),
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
    if isinstance(exc, ZenohConfigError):
        return str(exc)
    text = _plain(str(exc))
    for pattern, line in _KNOWN:
        match = pattern.search(text)
        if match:
            fields = match.groupdict()
            endpoint = fields.get("endpoint") or (f"tls/{fields['tls_at']}" if fields.get("tls_at") else
                                                  ", ".join(_suspects(endpoints, fields.get("protocol"))))
            host = endpoint.rpartition(":")[0]
            return line.format(endpoint=endpoint, host=host, address=host.partition("/")[2],
                               protocol=fields.get("protocol"), reason=fields.get("reason"))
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
                 durable: Callable[[], bool] | None = None, trusted: SignatureVerifier | None = None,
                 settings: ZenohSettings | None = None):
        """``durable()``: called before answering a command or deployment; True once the
        persisted state includes its effect (the reply carries ``"persisted"``). ``trusted``
        (:class:`protocol.signing.TrustedKeys`): a deployment must be signed by one of them.
        ``settings``: the session's configuration and whom it serves (default: a plain peer
        serving whoever reaches it)."""
        self._sup, self._db, self._bench = supervisor, db, bench
        self._trusted = trusted
        self._durable = durable
        self._timeout = reply_timeout_s
        settings = settings if settings is not None else PLAIN
        self._operators = settings.allowed_operators()
        # A claimed name is taken only from a plain peer: with certificates or a configuration
        # file (which may set up TLS), a name the querier claims proves nothing.
        self._claims = not settings.secure and settings.config_file is None
        self._refusals = _RefusalLog(supervisor)
        self.session = settings.open("runtime", listen, connect)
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
        # Last: its thread runs until close(), which a failed declaration above never reaches.
        self._outbox = _EventOutbox(lambda event: self._events.put(json.dumps(event.as_dict())))

    @property
    def refused(self) -> int:
        """Requests refused because their sender is not an allowed operator."""
        return self._refusals.count

    def publish_event(self, event: Event) -> None:
        """An event sink for the supervisor, called on the cycle thread: the event is queued,
        and serialized and put by the link's own thread (a mode switch logs several at once)."""
        self._outbox.add(event)

    @property
    def events_dropped(self) -> int:
        """Events never published: the outbox was full (the oldest go first), publishing one
        failed, or the link was closed."""
        return self._outbox.dropped + self._outbox.failed

    def close(self) -> None:
        self._outbox.close()  # what is queued goes out first
        self._token.undeclare()
        for entity in self._declared:
            entity.undeclare()
        self._events.undeclare()
        self.session.close()

    # --- handlers (Zenoh's threads) -------------------------------------------------------

    def _on_command(self, query: zenoh.Query) -> None:
        origin = self._admit(query, "command")
        if origin is None:
            return
        try:
            command = from_json(_payload(query))
        except CommandError as exc:
            self._reply(query, Result(False, self._sup.cycle, str(exc), Refusal.MALFORMED).as_dict())
            return
        self._reply(query, self._settled(self._wait(self._sup.submit(command, origin=origin))))

    def _on_status(self, query: zenoh.Query) -> None:
        origin = self._admit(query, "status")
        if origin is not None:
            self._reply(query, self._wait(self._sup.submit(StatusQuery(), origin=origin)))

    def _on_deploy(self, query: zenoh.Query) -> None:
        # Zenoh calls one queryable's callback one query at a time, so deployments are checked
        # one after another (never several at once competing with the cycle for the interpreter).
        origin = self._admit(query, "deploy")
        if origin is None:
            return
        params = query.parameters
        name = params.get("name")
        activate = params.get("activate", "true").lower() != "false"
        expected = params.get("sha256")
        data = _payload(query)
        try:
            coeffs = parse_coefficient_bytes(data, db=self._db, source=f"zenoh deploy {name or ''}".strip(),
                                             trusted=self._trusted)
            if expected and expected != coeffs.sha256:
                raise CoefficientError("$.sha256", f"file hashes to {coeffs.sha256[:12]}..., sender expected "
                                                   f"{expected[:12]}...")
            name = name or str(coeffs.metadata["method"])
            self._sup.check_deployable(name, coeffs)  # before the kernel: a wrong Ts costs nothing
            prepared = self._sup.prepare_deployment(Deployment(name, coeffs, make_kernel(coeffs), activate, data))
        except (CoefficientError, ValueError) as exc:
            self._reject(query, name, exc)
            return
        self._reply(query, self._settled(self._wait(self._sup.submit(prepared, origin=origin))))

    def _admit(self, query: zenoh.Query, request: str) -> str | None:
        """The request's origin for the event log (``zenoh NAME``: who sent it) if the querier
        is an allowed operator, or plain ``zenoh`` if no operators are named; else None, once
        the request is answered UNAUTHORIZED, counted and logged. Zenoh's access control
        decides first: this is the runtime's own second check."""
        if self._operators is None:
            return "zenoh"
        name, how = self._querier(query)
        if name in self._operators:
            return f"zenoh {name}"
        reason = (f"{request} refused: {how} {name!r} is not an allowed operator" if name else
                  f"{request} refused: {how}") + f" (allowed: {', '.join(sorted(self._operators))})"
        self._refusals.add(reason)
        self._reply(query, {"accepted": False, "cycle": self._sup.cycle, "refusal": "UNAUTHORIZED", "reason": reason})
        return None

    def _querier(self, query: zenoh.Query) -> tuple[str | None, str]:
        """Who sent ``query`` and how that is known: the common name of the certificate on the
        TLS link to the session its source info names, else (without certificates) the
        operator name its attachment claims."""
        zid = _source_zid(query)
        if zid is not None:
            for link in self.session.info.links():
                if str(link.zid) == zid and link.auth_identifier:
                    return link.auth_identifier, "certificate"
        if not self._claims:
            return None, "no certificate identifies its sender"
        claimed = claimed_operator(query.attachment)
        return (claimed, "claimed operator") if claimed else (None, "it names no operator")

    def _reject(self, query: zenoh.Query, name: str | None, exc: Exception) -> None:
        self.rejected += 1
        result = Result(False, self._sup.cycle, str(exc), Refusal.REJECTED_FILE)
        self._reply(query, result.as_dict())

    def _wait(self, future: concurrent.futures.Future) -> dict[str, Any]:
        """The definite outcome: the cycle's answer, or TIMEOUT for a request withdrawn unapplied."""
        try:
            answer = future.result(timeout=self._timeout)
        except TimeoutError:
            if future.cancel():
                return {"accepted": False, "cycle": self._sup.cycle, "refusal": "TIMEOUT",
                        "reason": f"timeout: no cycle boundary within {self._timeout} s; withdrawn, not applied"}
            try:
                answer = future.result(timeout=_TAKEN_WAIT_S)
            except TimeoutError:
                return {"accepted": None, "cycle": self._sup.cycle, "refusal": "PENDING",
                        "reason": "taken by the cycle thread, which gave no answer: see its events"}
        return answer.as_dict() if isinstance(answer, Result) else answer

    def _settled(self, answer: dict[str, Any]) -> dict[str, Any]:
        """``answer``, once the state it leaves is persisted (with the ``durable`` hook): a
        refusal can change state too (a deployment installed on standby, not selected)."""
        if self._durable is None or answer.get("refusal") in ("TIMEOUT", "PENDING"):
            return answer
        return {**answer, "persisted": bool(self._durable())}

    def _reply(self, query: zenoh.Query, body: dict[str, Any]) -> None:
        query.reply(query.key_expr, json.dumps(body))


def _payload(query: zenoh.Query) -> bytes:
    return query.payload.to_bytes() if query.payload is not None else b""


# --- who sent a request -------------------------------------------------------------------

MAX_ATTACHMENT_BYTES = 256
_OPERATOR_NAME = re.compile(r"[A-Za-z0-9_.@-]{1,64}")
_REFUSAL_EVENT_INTERVAL_S = 1.0  # a flood of refused requests must not push real events out of the ring


def operator_attachment(name: str) -> bytes:
    """The attachment a client sends with each request: the operator it speaks for."""
    if not _OPERATOR_NAME.fullmatch(name):
        raise ValueError(f"operator name {name!r}: 1 to 64 letters, digits, '_', '.', '@', '-'")
    return json.dumps({"operator": name}).encode()


def claimed_operator(attachment: zenoh.ZBytes | None) -> str | None:
    """The operator name an attachment from :func:`operator_attachment` claims, else None."""
    data = attachment.to_bytes() if attachment is not None else b""
    if not data or len(data) > MAX_ATTACHMENT_BYTES:
        return None
    try:
        name = json.loads(data).get("operator")
    except (ValueError, AttributeError):  # not JSON, or not an object
        return None
    return name if isinstance(name, str) and _OPERATOR_NAME.fullmatch(name) else None


def _source_zid(query: zenoh.Query) -> str | None:
    """The Zenoh session the querier says it is (source info is set by the sender, unchecked)."""
    info = query.source_info
    return str(info.source_id.zid) if info is not None else None


class _EventOutbox:
    """Events in order, from the cycle thread to a publishing thread: bounded
    (:data:`MAX_QUEUED_EVENTS`, the oldest dropped and counted), never blocking the caller; an
    event that cannot be published is counted (``failed``) and the next one tried."""

    def __init__(self, publish: Callable[[Event], None]):
        self._publish = publish
        self._queue: collections.deque[Event] = collections.deque(maxlen=MAX_QUEUED_EVENTS)
        self._ready = threading.Condition()
        self._closing = False
        self.dropped = 0  # overflowed, or added after close
        self.failed = 0  # the publisher raised
        self._thread = threading.Thread(target=self._run, name="fieldloop-events", daemon=True)
        self._thread.start()

    def add(self, event: Event) -> None:
        with self._ready:
            if self._closing:
                self.dropped += 1  # nothing publishes any more
                return
            if len(self._queue) == self._queue.maxlen:
                self.dropped += 1  # the append pushes the oldest out
            self._queue.append(event)
            self._ready.notify()

    def close(self, timeout_s: float = 2.0) -> None:
        """Publish what is queued (for at most ``timeout_s``), then stop; what the time left
        unpublished is counted in ``dropped`` (an event being put at that moment, in ``failed``
        if the put fails)."""
        with self._ready:
            self._closing = True
            self._ready.notify()
        self._thread.join(timeout_s)
        with self._ready:
            self.dropped += len(self._queue)
            self._queue.clear()

    def _run(self) -> None:
        while True:
            with self._ready:
                self._ready.wait_for(lambda: self._queue or self._closing)
                if not self._queue:
                    return  # closing, and everything is out
                event = self._queue.popleft()
            try:
                self._publish(event)
            except Exception:  # noqa: BLE001 - one event lost (counted), never the thread
                with self._ready:
                    self.failed += 1


class _RefusalLog:
    """Counts refused requests and logs them as ``refused`` events, at most one event a second
    (the next one says how many were refused in between)."""

    def __init__(self, supervisor: Supervisor):
        self._sup = supervisor
        self._lock = threading.Lock()  # Zenoh calls the handlers on several threads
        self.count = 0
        self._unlogged = 0
        self._logged_at = float("-inf")

    def add(self, reason: str) -> None:
        now = time.monotonic()
        with self._lock:
            self.count += 1
            self._unlogged += 1
            if now - self._logged_at < _REFUSAL_EVENT_INTERVAL_S:
                return
            refused, self._unlogged, self._logged_at = self._unlogged, 0, now
        more = f"; {refused - 1} more refused since the last such event" if refused > 1 else ""
        # From Zenoh's thread: the event ring and the event publisher take appends from any thread.
        self._sup.log_event("refused", reason + more)
