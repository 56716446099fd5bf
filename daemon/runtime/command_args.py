"""The arguments of a command, checked the same way whichever face it came by (Zenoh's
``cmd/<name>`` in ``daemon.net.commands``, the local control socket in ``daemon.runtime.requests``).

Each command accepts only its own arguments, so a typo is an error that names it and the runtime
never sees it; names are case-sensitive (``"PD"`` is refused).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from daemon.runtime.payload import unknown_keys

CONTROLLER_KINDS = ("pd", "afc")
_ARGS = {"enable": ("axis",), "disable": ("axis",), "reset": ("axis",), "controller": ("kind",),
         "gains": (), "config": (), "status": ()}


class CommandError(ValueError):
    pass


def check_args(name: str, args: dict[str, Any], axes: Sequence[str]) -> dict[str, Any]:
    """The arguments of command ``name`` (already decoded), checked; ``CommandError`` says why not."""
    if name not in _ARGS:
        raise CommandError(f"unknown command {name!r} (known: {', '.join(_ARGS)})")
    args = dict(args)
    allowed = _ARGS[name]
    unknown = unknown_keys(args, allowed, "argument")
    if unknown:
        raise CommandError(f"{name}: {unknown} (accepted: {', '.join(allowed) if allowed else 'none'})")
    if "axis" in args:
        axis = args["axis"]
        if axis is None:
            del args["axis"]
        elif not isinstance(axis, str) or axis not in axes:
            raise CommandError(f"{name}: axis {axis!r} is not a configured axis ({', '.join(axes)})")
    if name == "controller":
        kind = args.get("kind")
        if kind not in CONTROLLER_KINDS:
            raise CommandError(f"controller: kind must be one of {', '.join(CONTROLLER_KINDS)}, got {kind!r}")
    return args
