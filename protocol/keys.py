"""Zenoh key expressions of a bench: ``fieldloop/<bench>/<node>/<leaf>``.

Supervisory traffic of the runtime node (all payloads UTF-8 JSON unless noted):

=====================================  ===========  ============================================
key                                    kind         payload
=====================================  ===========  ============================================
``fieldloop/<b>/runtime/command``      query        a command (runtime.commands JSON) -> result
``fieldloop/<b>/runtime/deploy``       query        a coefficient file's bytes; parameters
                                                    ``name``, ``activate``, ``sha256`` -> result
``fieldloop/<b>/runtime/status``       query        (none) -> the active configuration
``fieldloop/<b>/runtime/events``       put          one supervisor event per put
``fieldloop/<b>/runtime/telemetry``    put          per-cycle telemetry (runtime.telemetry)
``fieldloop/<b>/<node>/alive``         liveliness   a node's presence token
``fieldloop/<b>/<node>/<Message>``     put          plant I/O: one CAN frame of a message the
                                                    node sends (protocol.zenoh_sample)
=====================================  ===========  ============================================

A bench name, node names and message names are single key chunks: no ``/``, no wildcards. So
every plant I/O key of a node is matched by ``fieldloop/<b>/<node>/*``, the pattern Zenoh's
access control admits per role (runtime.zenoh_link.SENDS); a message may not take the name of
a supervisory leaf (:data:`RESERVED_LEAVES`).
"""

from __future__ import annotations

import re

ROOT = "fieldloop"
RUNTIME_NODE = "runtime"
_CHUNK = re.compile(r"^[A-Za-z0-9_.-]+$")
RESERVED_LEAVES = frozenset({"command", "deploy", "status", "events", "telemetry", "alive"})


def key(bench: str, node: str, leaf: str) -> str:
    for what, chunk in (("bench", bench), ("node", node), ("leaf", leaf)):
        if not _CHUNK.match(chunk):
            raise ValueError(f"{what} {chunk!r} must be one key chunk of letters, digits, '_', '.', '-'")
    return f"{ROOT}/{bench}/{node}/{leaf}"


def node_signals(bench: str, node: str) -> str:
    """Every key one node puts on: ``fieldloop/<bench>/<node>/*`` (its frames, and for the
    runtime its events and telemetry)."""
    return key(bench, node, "x")[:-1] + "*"


def frame_key(bench: str, node: str, message: str) -> str:
    """Where ``node`` puts the frames of DBC message ``message``: ``fieldloop/<bench>/<node>/<message>``;
    ValueError for a message named like a supervisory leaf."""
    if message in RESERVED_LEAVES:
        raise ValueError(f"message {message!r} cannot be put on Zenoh: its key is the supervisory "
                         f"'{message}' key")
    return key(bench, node, message)


def command_key(bench: str) -> str:
    return key(bench, RUNTIME_NODE, "command")


def deploy_key(bench: str) -> str:
    return key(bench, RUNTIME_NODE, "deploy")


def status_key(bench: str) -> str:
    return key(bench, RUNTIME_NODE, "status")


def events_key(bench: str) -> str:
    return key(bench, RUNTIME_NODE, "events")


def alive_key(bench: str, node: str) -> str:
    return key(bench, node, "alive")
