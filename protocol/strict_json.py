"""Reading a JSON document strictly, for every file format fieldloop loads.

NaN and Infinity are parsed (as floats) so the format's own validation can name the field
that holds them; duplicate keys, non-UTF-8 text, integer literals past Python's digit limit,
files past a size limit and nesting past :data:`MAX_JSON_DEPTH` are refused here with one
error type. The size is known before a file is read and the depth before anything recurses
(``json``'s scanner, and every walk over the parsed document), so a hostile file costs
bounded time and memory.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Any

import numpy as np

MAX_JSON_DEPTH = 32  # arrays and objects; a coefficient file nests 7 deep, a matrix 2
DEFAULT_MAX_BYTES = 16 * 1024 * 1024  # for formats that name no limit of their own

# A string literal, escapes included. It always matches at a quote (an unterminated string
# runs to the end of the text), so the scan never backtracks and stays linear.
_STRING = re.compile(r'"[^"\\]*(?:\\[\s\S]?[^"\\]*)*(?:"|\Z)')
_NOT_BRACKET = re.compile(r"[^\[\]{}]+")
# Opening brackets step +1, closing ones -1 (0xFF read as int8).
_STEPS = bytes.maketrans(b"[{]}", b"\x01\x01\xff\xff")


class StrictJsonError(ValueError):
    """The file is not a JSON document we accept; the message says why (no field path)."""


def read_bounded(path: str | os.PathLike[str], max_bytes: int) -> bytes:
    """The bytes of the file at ``path``, refused (StrictJsonError) past ``max_bytes``: the size
    is checked before reading and the read itself is bounded (a pipe or device has no size).
    Files that are judged by who may change them (keys, certificates) are read by
    protocol.key_files.read_regular_file instead."""
    try:
        with open(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            if size > max_bytes:
                raise StrictJsonError(f"{size} bytes: larger than {max_bytes} bytes")
            data = f.read(max_bytes + 1)
    except OSError as exc:
        raise StrictJsonError(f"cannot read {os.fspath(path)}: {exc.strerror or exc}") from exc
    if len(data) > max_bytes:
        raise StrictJsonError(f"larger than {max_bytes} bytes")
    return data


def read_strict_json(path: str | Path, max_bytes: int = DEFAULT_MAX_BYTES,
                     max_depth: int = MAX_JSON_DEPTH) -> Any:
    """The document in the file at ``path``, at most ``max_bytes`` long."""
    return parse_strict_json(read_bounded(path, max_bytes), max_depth=max_depth)


def parse_strict_json(data: bytes, max_depth: int = MAX_JSON_DEPTH) -> Any:
    """The document in ``data`` (UTF-8 JSON), e.g. a file received over the network; the
    caller bounds ``len(data)``."""
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise StrictJsonError(f"not UTF-8 text: {exc.reason} at byte {exc.start}") from exc
    depth = nesting_depth(text)
    if depth > max_depth:
        raise StrictJsonError(f"nested {depth} levels deep, more than the {max_depth} a document may have")
    try:
        return json.loads(text, parse_constant=float, object_pairs_hook=_no_duplicate_keys)
    except json.JSONDecodeError as exc:
        raise StrictJsonError(f"not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") from exc
    except RecursionError:  # only with a max_depth near the interpreter's recursion limit
        raise StrictJsonError("not valid JSON: nested too deeply") from None
    except StrictJsonError:
        raise
    except ValueError as exc:  # e.g. an integer literal beyond Python's digit limit
        raise StrictJsonError(f"not valid JSON: {exc}") from exc


def nesting_depth(text: str) -> int:
    """The deepest nesting of arrays and objects in JSON ``text``, brackets inside strings not
    counted; linear time, no recursion (for invalid JSON, a bound the parser then refuses)."""
    brackets = _NOT_BRACKET.sub("", _STRING.sub("", text))
    if not brackets:
        return 0
    steps = np.frombuffer(brackets.encode("ascii").translate(_STEPS), dtype=np.int8)
    return int(np.cumsum(steps, dtype=np.int64).max())


def _no_duplicate_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise StrictJsonError(f"duplicate key {key!r} in one object")
        out[key] = value
    return out
