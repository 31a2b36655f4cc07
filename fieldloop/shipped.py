"""Where the shipped coefficient files, plant files, benches and drills are, and how a path a
user gives is found.

In a checkout they are ``examples/`` and ``drills/`` at the top; a regular install carries
the same two folders inside this package (pyproject.toml), with the same relative layout.
"""

from __future__ import annotations

from pathlib import Path

_PACKAGE = Path(__file__).resolve().parent


def shipped_root() -> Path:
    """The folder holding ``examples/`` and ``drills/``: this package when installed, else the
    checkout it lives in."""
    return _PACKAGE if (_PACKAGE / "examples").is_dir() else _PACKAGE.parent


def shipped(relative: str | Path) -> Path:
    """A shipped file by its path in the checkout, e.g. ``examples/boiler_pi.json``."""
    return shipped_root() / relative


def find_file(path: str | Path, base: Path | None = None) -> Path:
    """``path`` as given if absolute; else the first that exists of: relative to ``base`` (the
    file that names it), to the working directory, and to the shipped folders (the top, then
    drills/ and examples/, so a shipped drill's ``../examples/boiler_pi.json`` still holds in
    a copy of it elsewhere). When none exists, the path as given (relative to ``base`` if
    any), so the caller's error names it."""
    path = Path(path)
    if path.is_absolute():
        return path
    root = shipped_root()
    candidates = ([base / path] if base is not None else []) + [Path.cwd() / path, root / path,
                                                                root / "drills" / path, root / "examples" / path]
    for candidate in candidates:
        if candidate.exists():
            return candidate
    return candidates[0]
