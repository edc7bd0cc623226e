"""JSON from a request, parsed under one set of rules for every place that takes JSON.

The body of an ``application/json`` pose request, the multipart ``camera`` field, a multipart
option given as JSON (``objects=[1, 2]``, ``min_confidence=0.5``): all are read here, so that
they refuse the same things with a typed error naming the field (and the path inside it):

- text that is not UTF-8 JSON;
- more than ``MAX_CONTAINERS`` objects and arrays, more than ``MAX_VALUES`` values (counted
  cheaply on the text before parsing, so a body of a million empty arrays is never built),
  or nesting deeper than ``MAX_DEPTH``;
- the same key twice in one object (JSON leaves it undefined; Python would keep the last);
- ``NaN``, ``Infinity`` and numbers that overflow a float64 (``1e400``);
- integers beyond +-(2**53 - 1), the range every JSON implementation represents exactly
  (this also refuses the 4,300-digit ones Python cannot convert).
"""

from __future__ import annotations

import json
import math
from typing import Any

from service.errors import InputError, echo

MAX_DEPTH = 32
MAX_CONTAINERS = 1_000
MAX_VALUES = 10_000
MAX_SAFE_INTEGER = 2**53 - 1


class _Refused:
    """Put in place of a value that breaks a rule, and reported with its path after parsing."""

    __slots__ = ("key", "reason")

    def __init__(self, reason: str, key: str | None = None) -> None:
        self.reason = reason
        self.key = key


def _parse_int(text: str) -> int | _Refused:
    if len(text.lstrip("-")) > 16:  # 2**53 has 16 digits; no int() on a 5,000-digit string
        return _Refused("integer out of range (at most 2**53 - 1 in size)")
    value = int(text)
    if abs(value) > MAX_SAFE_INTEGER:
        return _Refused("integer out of range (at most 2**53 - 1 in size)")
    return value


def _parse_float(text: str) -> float | _Refused:
    value = float(text)
    return value if math.isfinite(value) else _Refused("number out of range for a float64")


def _parse_constant(text: str) -> _Refused:
    return _Refused(f"{text} is not a JSON number")


def _object(pairs: list[tuple[str, Any]]) -> dict[str, Any] | _Refused:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            return _Refused(f"key {echo(key)} is given twice", key=key)
        out[key] = value
    return out


def _path(prefix: str, parts: tuple[str | int, ...], field: str) -> str:
    """``camera.fx``, ``objects.2``: the dotted location, as validation errors name fields."""
    text = ".".join([prefix, *map(str, parts)] if prefix else list(map(str, parts)))
    return text or field


def _check(value: Any, *, field: str, prefix: str, error: type[InputError]) -> None:
    """Walk the parsed value (at most MAX_VALUES nodes) for refused values and depth."""
    stack: list[tuple[Any, tuple[str | int, ...]]] = [(value, ())]
    while stack:
        node, parts = stack.pop()
        if isinstance(node, _Refused):
            if node.key is not None:
                parts = (*parts, node.key)
            where = _path(prefix, parts, field)
            raise error(f"{where}: {node.reason}", field=where)
        if len(parts) > MAX_DEPTH:
            where = _path(prefix, parts[:2], field)
            raise error(f"{where}: nested deeper than {MAX_DEPTH} levels", field=where)
        if isinstance(node, dict):
            stack.extend((v, (*parts, echo(k, 32) if len(k) > 32 else k)) for k, v in node.items())
        elif isinstance(node, list):
            stack.extend((v, (*parts, i)) for i, v in enumerate(node))


def load_json(
    text: str | bytes,
    *,
    field: str,
    error: type[InputError] = InputError,
    path_error: type[InputError] | None = None,
    path_prefix: str | None = None,
) -> Any:
    """Parse ``text`` under the rules above.

    Args:
        text: the JSON text (bytes must be UTF-8).
        field: the request field it came in, named by ``error`` when the text is unreadable.
        error: raised for text that is not JSON, too big or too deeply nested.
        path_error: raised (default ``error``) for a refused value inside valid JSON, naming
            its location: ``path_prefix`` (default ``field``) then the keys and indices,
            dotted (``camera.fx``; an empty prefix for a request body).
    """
    prefix = field if path_prefix is None else path_prefix
    if isinstance(text, bytes | bytearray):
        try:
            text = bytes(text).decode("utf-8")
        except UnicodeDecodeError:
            raise error(f"{field} is not UTF-8 text", field=field) from None
    containers = text.count("{") + text.count("[")
    if containers > MAX_CONTAINERS or text.count(",") >= MAX_VALUES:
        raise error(
            f"{field} holds more than {MAX_CONTAINERS} objects and arrays or {MAX_VALUES} values",
            field=field,
        )
    try:
        value = json.loads(
            text,
            parse_int=_parse_int,
            parse_float=_parse_float,
            parse_constant=_parse_constant,
            object_pairs_hook=_object,
        )
    except RecursionError:
        raise error(f"{field}: nested deeper than {MAX_DEPTH} levels", field=field) from None
    except json.JSONDecodeError as exc:
        raise error(
            f"{field} is not valid JSON ({exc.msg} at line {exc.lineno} column {exc.colno})",
            field=field,
        ) from None
    except ValueError:  # a number the hooks could not read
        raise error(f"{field} holds a number that cannot be read", field=field) from None
    _check(value, field=field, prefix=prefix, error=path_error or error)
    return value
