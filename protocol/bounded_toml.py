"""TOML files read within bounds: size before reading, nesting depth before parsing.

``tomllib`` parses nested arrays and inline tables by recursion, so a page of ``[[[[...`` raises
RecursionError (a traceback, not a refusal). No TOML library offers a depth limit, so a short
scan of the text measures the nesting first: brackets and braces outside strings and comments.
Table headers (``[a]``, ``[[a]]``) open and close on their line and count as at most two.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

from protocol.errors import ConfigurationError
from protocol.strict_json import StrictJsonError, read_bounded

MAX_DEPTH = 32


def nesting_depth(text: str) -> int:
    """The deepest nesting of ``[`` and ``{`` in ``text`` outside strings and comments."""
    depth = deepest = 0
    i, n = 0, len(text)
    while i < n:
        c = text[i]
        if c == "#":
            i = text.find("\n", i)
            i = n if i < 0 else i
            continue
        if c in "\"'":
            i = _string_end(text, i)
            continue
        if c in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif c in "]}":
            depth = max(depth - 1, 0)
        i += 1
    return deepest


def _string_end(text: str, i: int) -> int:
    """The index after the string starting at ``i`` (basic, literal, and their multi-line forms)."""
    quote = text[i]
    if text.startswith(quote * 3, i):
        end = text.find(quote * 3, i + 3)
        while quote == '"' and end > 0 and _escaped(text, end):
            end = text.find(quote * 3, end + 1)
        return len(text) if end < 0 else end + 3
    j = i + 1
    while j < len(text) and text[j] not in (quote, "\n"):
        j += 2 if quote == '"' and text[j] == "\\" else 1
    return j + 1


def _escaped(text: str, at: int) -> bool:
    backslashes = 0
    while at - 1 - backslashes >= 0 and text[at - 1 - backslashes] == "\\":
        backslashes += 1
    return backslashes % 2 == 1


def load_toml(path: str | Path, max_bytes: int, error: type[ConfigurationError]) -> dict:
    """``path`` parsed, or ``error(path, reason)``: larger than ``max_bytes`` (checked before
    reading, protocol.strict_json.read_bounded), nested deeper than :data:`MAX_DEPTH`, not
    UTF-8 or not TOML."""
    path = Path(path)
    try:
        text = read_bounded(path, max_bytes).decode("utf-8")
    except StrictJsonError as exc:
        raise error(str(path), str(exc)) from exc
    except UnicodeDecodeError as exc:
        raise error(str(path), f"cannot read: {exc}") from exc
    if nesting_depth(text) > MAX_DEPTH:
        raise error(str(path), f"nested deeper than {MAX_DEPTH} levels of [ and {{")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(str(path), f"cannot read: {exc}") from exc
