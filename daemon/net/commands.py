"""Command queries (``cmd/<name>``): argument parsing and the call into the runtime. Pure.

Arguments come as a JSON object in the query payload and/or as selector parameters
(``cmd/enable?axis=x``); an argument given both ways, or twice in the payload, is refused (it
has no single meaning). The payload is decoded by ``daemon.runtime.payload`` and the arguments are
checked by ``daemon.runtime.command_args.check_args``: the same decoder and the same rules as the local control socket
(``daemon.runtime.requests``). Each command accepts only its own arguments, so a typo is an
error that names it and the runtime never sees it; names are case-sensitive (``"PD"`` is refused):

    enable | disable | reset   optional "axis": a configured axis (default: every axis)
    controller                 "kind": "pd" | "afc"
    gains | config | status    no arguments (status: the control socket's; Zenoh has a queryable)

Every reply is a JSON object with ``ok``; ``error`` says why when it is false.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from daemon.net.keys import COMMANDS
from daemon.runtime.command_args import CONTROLLER_KINDS, CommandError, check_args
from daemon.runtime.payload import PayloadError, decode_object

__all__ = ["CONTROLLER_KINDS", "MAX_ARGS_BYTES", "CommandError", "check_args", "parse_args", "run"]

MAX_ARGS_BYTES = 1024


def parse_args(name: str, payload: bytes | None, params: Mapping[str, str] | Iterable[tuple[str, str]],
               axes: Sequence[str]) -> dict[str, Any]:
    """``params``: the selector parameters, a mapping or the ``(key, value)`` pairs of a
    ``zenoh.Parameters`` (whose repeats, ``?axis=x;axis=y``, are refused here)."""
    if name not in COMMANDS:
        raise CommandError(f"unknown command {name!r} (known: {', '.join(COMMANDS)})")
    args: dict[str, Any] = {}
    for k, v in (params.items() if isinstance(params, Mapping) else params):
        if k in args:
            raise CommandError(f"{name}: selector parameter {k!r} appears more than once")
        args[k] = v
    if payload:
        if len(payload) > MAX_ARGS_BYTES:
            raise CommandError(f"arguments are {len(payload)} bytes, more than the {MAX_ARGS_BYTES} allowed")
        try:
            obj = decode_object(payload, "arguments")
        except PayloadError as exc:
            raise CommandError(f"{name}: arguments are not a valid UTF-8 JSON object: {exc.reason}") from None
        both = sorted(k for k in obj if k in args)
        if both:
            raise CommandError(f"{name}: argument{'s' if len(both) > 1 else ''} {', '.join(repr(k) for k in both)} "
                               "given both as a selector parameter and in the payload")
        args.update(obj)
    return check_args(name, args, axes)


def run(handle, name: str, args: Mapping[str, Any]) -> dict[str, Any]:
    """Call the runtime; a raise becomes ``{"ok": false, "error": ...}``, never a dead worker."""
    try:
        reply = handle.command(name, dict(args) or None)
    except Exception as exc:  # noqa: BLE001 - whatever the runtime raised, the querier gets an answer
        return {"ok": False, "error": f"{name} failed in the runtime: {exc!r}"}
    if not isinstance(reply, Mapping):
        return {"ok": False, "error": f"{name}: the runtime answered {type(reply).__name__}, not an object"}
    out = dict(reply)
    out.setdefault("ok", False)
    return out
