"""One request of the local control socket: a line of bytes in, the reply object out. Pure.

The connection handling (``control_socket.ControlServer``) reads a line and calls ``handle_line``;
nothing here touches a socket, so a request that cannot be decoded, or that the runtime refuses,
is always a reply, never an exception that ends the client's connection.

The same decoder and the same rules as the Zenoh face (``daemon.runtime.payload``,
``daemon.runtime.command_args.check_args``, ``daemon.runtime.targets.TargetValidator``): UTF-8 JSON object,
no NaN, no repeated key, at most ``payload.MAX_DEPTH`` deep, case-sensitive names, no unknown
field. Requests::

    {"cmd": "status" | "gains" | "config"}
    {"cmd": "enable" | "disable" | "reset", "axis": "x"}          axis optional: every axis
    {"cmd": "controller", "kind": "pd" | "afc"}
    {"cmd": "move", "id": "...", "positions_m": {"x": 0.12}, "move_time_s": 0.5,
     "max_velocity_m_per_s": 0.2}                                   the last three optional
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from daemon.runtime.api import TargetRequest
from daemon.runtime.command_args import CommandError, check_args
from daemon.runtime.payload import PayloadError, decode_object, json_type, unknown_keys
from daemon.runtime.targets import TargetValidator

COMMANDS = ("status", "enable", "disable", "reset", "controller", "gains", "config", "move")
MOVE_FIELDS = ("id", "positions_m", "move_time_s", "max_velocity_m_per_s")
DEFAULT_MOVE_ID = "ctl"


def move_request(validator: TargetValidator, req: Mapping[str, Any]) -> TargetRequest | str:
    """A ``move`` request's fields (``cmd`` removed) to a ``TargetRequest``, or the reason it is
    refused: a target's rules (finite numbers, known axes, inside the soft limits less the
    margin, bounded move time and velocity) plus no field a move does not know."""
    unknown = unknown_keys(req, MOVE_FIELDS)
    if unknown:
        return f"move: {unknown} (known: {', '.join(MOVE_FIELDS)})"
    positions = req.get("positions_m")
    if not isinstance(positions, dict) or not positions:
        return f"positions_m must be a non-empty object {{axis: metres}}, got {json_type(positions)}"
    obj: dict[str, Any] = {f"{axis}_m": value for axis, value in positions.items()}
    for name in ("move_time_s", "max_velocity_m_per_s"):
        if req.get(name) is not None:
            obj[name] = req[name]
    try:
        tid = validator.target_id({"id": DEFAULT_MOVE_ID if req.get("id") is None else req["id"]})
        return validator.request(tid, obj)
    except PayloadError as rej:
        return rej.reason


def handle_line(line: bytes, handle, validator: TargetValidator, axes: Sequence[str], log=None) -> dict[str, Any]:
    """The reply to one request line (see the module docstring)."""
    try:
        req = decode_object(line, "request")
    except PayloadError as exc:
        return {"ok": False, "code": exc.code, "error": exc.reason}
    cmd = req.pop("cmd", None)
    if not isinstance(cmd, str):
        return {"ok": False, "code": "schema", "error": 'a request is a JSON object with a "cmd" string'}
    if cmd not in COMMANDS:
        return {"ok": False, "code": "schema", "error": f"unknown cmd {cmd!r} (known: {', '.join(COMMANDS)})"}
    if log is not None:
        log.info("control request", cmd=cmd, args=req)
    if cmd == "move":
        target = move_request(validator, req)
        if isinstance(target, str):
            return {"ok": False, "error": target}
        r = handle.submit_target(target)
        return {"ok": r.accepted, "error": r.reason or None, "superseded": r.superseded, "replanned": r.replanned,
                "planned_duration_s": r.planned_duration_s}
    try:
        args = check_args(cmd, req, axes)
    except CommandError as exc:
        return {"ok": False, "error": str(exc)}
    try:
        return handle.command(cmd, args)
    except Exception as exc:  # noqa: BLE001 - the runtime's bug: an answer, not a dead connection
        return {"ok": False, "error": f"{cmd} failed in the runtime: {exc!r}"}
