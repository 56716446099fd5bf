"""One JSON decoder for every request the daemon takes: a target over Zenoh, a command's
arguments over Zenoh, and a line of the local control socket. Pure.

The same rules on both faces, so a payload one face refuses the other refuses too:

* UTF-8 (``encoding``);
* at most ``MAX_DEPTH`` nested arrays/objects (``json``). The C parser stops a deep payload with
  a ``RecursionError`` at its recursion limit (~1000), which is caught here and answered; what it
  does parse is then measured by an iterative walk (no recursion), so neither 60 kB of ``[[[[...``
  nor a 900-deep object that parses can reach a caller, a log renderer or ``json.dumps``;
* JSON without NaN/Infinity (``non_finite``) and without a key repeated in any object
  (``schema``): ``{"axis": "x", "axis": "y"}`` has no single meaning, so it has none here;
* an object at the top (``schema``).

Names (command names, controller kinds, axis names, field names) are compared case-sensitively,
in lowercase as documented; ``"PD"`` is not ``"pd"`` on either face.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from typing import Any

# Rejection codes shared with ``daemon.runtime.targets`` (which re-exports them).
ENCODING = "encoding"
JSON = "json"
NON_FINITE = "non_finite"
SCHEMA = "schema"

#: Deepest nesting a request may have. Targets and command arguments are flat objects (depth 1);
#: the control socket's ``move`` carries ``positions_m`` (depth 2). 8 leaves room and is far
#: below the recursion limit of any JSON parser or log renderer that will see the object.
MAX_DEPTH = 8


class PayloadError(ValueError):
    """A request refused before its meaning is looked at: ``code`` for machines, ``reason`` for people."""

    def __init__(self, code: str, reason: str) -> None:
        super().__init__(reason)
        self.code = code
        self.reason = reason


def nesting_depth(obj: Any) -> int:
    """Deepest nesting of arrays/objects in a decoded value (1 for a flat object), iteratively."""
    depth = 0
    stack = [(obj, 1)]
    while stack:
        v, d = stack.pop()
        children: Iterable[Any]
        if isinstance(v, dict):
            children = v.values()
        elif isinstance(v, list):
            children = v
        else:
            continue
        if d > depth:
            depth = d
            if depth > MAX_DEPTH:
                return depth  # enough to refuse: the rest need not be walked
        stack.extend((c, d + 1) for c in children)
    return depth


def decode_object(data: bytes | str, what: str = "payload") -> dict[str, Any]:
    """``data`` as a JSON object, or ``PayloadError`` with the code and the reason."""
    if isinstance(data, (bytes, bytearray, memoryview)):
        data = bytes(data)
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise PayloadError(ENCODING, f"{what} is not valid UTF-8 (byte 0x{data[exc.start]:02x} at offset "
                                         f"{exc.start})") from None
    else:
        text = data
    try:
        obj = _DECODER.decode(text)
    except PayloadError:
        raise
    except json.JSONDecodeError as exc:
        raise PayloadError(JSON,
                           f"{what} is not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") from None
    except RecursionError:
        raise PayloadError(JSON, f"{what} nests deeper than the parser's recursion limit "
                                 f"(at most {MAX_DEPTH} levels are allowed)") from None
    except ValueError as exc:  # an int of more than 4300 digits
        raise PayloadError(JSON, f"{what} is not valid JSON: {exc}") from None
    # Every array or object opens with a bracket, so a text with at most MAX_DEPTH of them nests
    # no deeper (brackets inside strings only over-count): the walk is for the rest. Two C scans
    # instead of a Python walk per message, which a flood of flat objects makes worth it.
    if text.count("{") + text.count("[") <= MAX_DEPTH:
        depth = 1
    else:
        depth = nesting_depth(obj)
    if depth > MAX_DEPTH:
        raise PayloadError(JSON, f"{what} nests {depth} levels deep, more than the {MAX_DEPTH} allowed")
    if not isinstance(obj, dict):
        raise PayloadError(SCHEMA, f"{what} must be a JSON object, got {json_type(obj)}")
    return obj


def _no_repeated_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in pairs:
        if k in out:
            raise PayloadError(SCHEMA, f"field {k!r} appears more than once")
        out[k] = v
    return out


def _no_constants(name: str) -> Any:
    raise PayloadError(NON_FINITE, f"payload contains {name}: values must be finite numbers (and {name} is not JSON)")


#: Built once: ``json.loads`` with hooks builds a new decoder for every call (~2 us, a sixth of a
#: rejected message's cost). A JSONDecoder keeps no state between calls, so one is shared.
_DECODER = json.JSONDecoder(object_pairs_hook=_no_repeated_keys, parse_constant=_no_constants)


def unknown_keys(keys: Iterable[str], known: Iterable[str], noun: str = "field") -> str:
    """"" when every key is known, else ``unknown field 'a'`` / ``unknown fields 'a', 'b'`` (sorted):
    the start of the reason every face gives for a name it does not accept."""
    known = set(known)
    unknown = sorted(k for k in keys if k not in known)
    if not unknown:
        return ""
    return f"unknown {noun}{'s' if len(unknown) > 1 else ''} {', '.join(repr(k) for k in unknown)}"


def json_type(v: Any) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "boolean"
    if isinstance(v, (int, float)):
        return "number"
    if isinstance(v, str):
        return "string"
    if isinstance(v, list):
        return "array"
    if isinstance(v, dict):
        return "object"
    return type(v).__name__
