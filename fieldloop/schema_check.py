"""Documents checked against a JSON Schema, with errors a user can act on.

jsonschema finds the violations; this turns the first one (in document order) into a
:class:`~protocol.errors.ConfigurationError` naming the key as ``events[2].at_min``, with the
nearest known name for a typo, the unit (a schema's ``x-unit``) for a number out of range, and
"needs exactly one of ..." for a ``oneOf`` of ``required`` alternatives. Numbers must be
finite: TOML and Python's JSON admit ``inf`` and ``nan``, and a bound of ``nan`` would make
every comparison false.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Iterable, Iterator, Mapping
from typing import Any

import jsonschema

from protocol.errors import ConfigurationError


def _finite_number(checker, instance) -> bool:
    return (isinstance(instance, (int, float)) and not isinstance(instance, bool)
            and math.isfinite(instance))


_Validator = jsonschema.validators.extend(
    jsonschema.Draft202012Validator,
    type_checker=jsonschema.Draft202012Validator.TYPE_CHECKER.redefine("number", _finite_number),
)


class SchemaChecker:
    """``check(doc)`` raises ``error(field, reason)`` (a ConfigurationError subclass) for the
    first violation of ``schema``."""

    def __init__(self, schema: Mapping[str, Any], error: type[ConfigurationError]):
        self._validator = _Validator(schema)
        self._error = error

    def check(self, doc: Any) -> None:
        errors = sorted(self._validator.iter_errors(doc), key=_document_order)
        if errors:
            field, reason = explain(errors[0])
            raise self._error(field, reason)


def _document_order(error: jsonschema.ValidationError) -> tuple:
    """Sort key: the error's path with list indices as numbers (events[2] before events[10])."""
    return [(0, p, "") if isinstance(p, int) else (1, 0, str(p)) for p in error.absolute_path], error.validator


def explain(error: jsonschema.ValidationError) -> tuple[str, str]:
    """``(field, reason)`` for one violation."""
    where = _field(error.absolute_path)
    schema, instance = error.schema, error.instance
    if error.validator == "additionalProperties" and isinstance(instance, dict):
        known = list(schema.get("properties", {}))
        for key in _unknown(instance, schema):
            return _join(where, key), f"unknown key{nearest(key, known) or '; known: ' + ', '.join(known)}"
    if error.validator == "oneOf":
        options = [r for option in error.validator_value for r in option.get("required", [])]
        given = [a for a in options if a in instance] if isinstance(instance, dict) else []
        return where, f"needs exactly one of {', '.join(options)}" + (f"; has {', '.join(given)}" if given else "")
    if error.validator == "dependentRequired":
        key = next(k for k, needs in schema["dependentRequired"].items() if k in instance
                   and any(n not in instance for n in needs))
        return _join(where, key), f"goes with {' and '.join(schema['dependentRequired'][key])}"
    if error.validator == "required":
        missing = next(k for k in error.validator_value if k not in instance)
        return _join(where, missing), "missing"
    if error.validator == "enum":
        return where, (f"{instance!r} is not one of {', '.join(map(str, error.validator_value))}"
                       f"{nearest(instance, error.validator_value)}")
    if error.validator == "type":
        want = error.validator_value
        what = "a finite number" if want == "number" else f"a{'n' if str(want)[0] in 'aeiou' else ''} {want}"
        return where, f"must be {what}, got {_short(instance)}"
    unit = schema.get("x-unit")
    return where, _short_message(error) + (f" ({unit})" if unit else "")


def nearest(name, names: Iterable) -> str:
    """``"; did you mean 'X'?"`` for the closest of ``names`` (case-blind), or ``""``."""
    by_lower = {str(n).lower(): str(n) for n in names}
    near = difflib.get_close_matches(str(name).lower(), list(by_lower), n=1, cutoff=0.5)
    return f"; did you mean {by_lower[near[0]]!r}?" if near else ""


def _short(instance: Any, limit: int = 80) -> str:
    """``repr(instance)``, cut: a hostile value must not flood the message."""
    text = repr(instance)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _short_message(error: jsonschema.ValidationError) -> str:
    text = error.message
    return text if len(text) <= 200 else text[:197] + "..."


def _unknown(instance: dict, schema: dict) -> Iterator[str]:
    known = schema.get("properties", {})
    return (k for k in sorted(map(str, instance)) if k not in known)


def _field(path) -> str:
    out = ""
    for part in path:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "$"


def _join(where: str, key: str) -> str:
    return key if where == "$" else f"{where}.{key}"
