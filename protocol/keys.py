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
``fieldloop/<b>/<node>/cycle``         put          plant I/O: the CAN frames the node sent in
                                                    one cycle (protocol.zenoh_sample)
=====================================  ===========  ============================================

A bench name and node names are single key chunks: no ``/``, no wildcards. So a node's plant
I/O key is matched by ``fieldloop/<b>/<node>/*``, the pattern Zenoh's access control admits per
role (runtime.zenoh_link.SENDS). Message names appear in no key: a DBC may name its messages
as it likes.
"""

from __future__ import annotations

import re

ROOT = "fieldloop"
RUNTIME_NODE = "runtime"
_CHUNK = re.compile(r"^[A-Za-z0-9_.-]+$")


def key(bench: str, node: str, leaf: str) -> str:
    for what, chunk in (("bench", bench), ("node", node), ("leaf", leaf)):
        if not _CHUNK.match(chunk):
            raise ValueError(f"{what} {chunk!r} must be one key chunk of letters, digits, '_', '.', '-'")
    return f"{ROOT}/{bench}/{node}/{leaf}"


def node_signals(bench: str, node: str) -> str:
    """Every key one node puts on: ``fieldloop/<bench>/<node>/*`` (its cycle samples, and for
    the runtime its events and telemetry)."""
    return key(bench, node, "x")[:-1] + "*"


def cycle_key(bench: str, node: str) -> str:
    """Where ``node`` puts its plant I/O, one sample per cycle: ``fieldloop/<bench>/<node>/cycle``."""
    return key(bench, node, "cycle")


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
