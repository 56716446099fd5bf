"""The emulator's control commands, one dispatcher for both faces (UDP and CANopen).

A control request is a CONTROL frame of ``hal.wire`` with a JSON object ``{"id", "cmd", ...}``;
the reply is an object (``ok`` and ``id`` added by the face's socket loop). The commands and what
they answer are the same on both faces, so ``hydrotrack-emulator fault|status|ping``, the tests and
the HAL's truth tap speak one language to either; a face differs only in what it implements:

    ping                              {"pong": true, "t_ns": monotonic ns}
    info                              the face's ``info()``
    status                            the face's ``status()``
    subscribe_truth/unsubscribe_truth the sender's address joins/leaves ``subscribers``; on
                                      subscribe the present instant goes to it at once
    fault  kind [axis] [device] args  ``inject(kind, axis, device, **args)``, then the faults
    clear  [axis] [device] [kind]     ``clear(axis, device, kind)``, then the faults
    anything else                     the face's ``extra(cmd, req)`` (CAN: ``node``), else refused
"""

from __future__ import annotations

import time
from typing import Any, Protocol

Address = tuple[str, int]
_NOT_ARGS = ("id", "cmd", "kind", "axis", "device")


class ControlFace(Protocol):
    subscribers: list[Address]

    def info(self) -> dict[str, Any]: ...

    def status(self) -> dict[str, Any]: ...

    def send_truth(self, addr: Address) -> None: ...

    def inject(self, kind: str, axis: str | None = None, device: str | None = None, **args: Any) -> None: ...

    def clear(self, axis: str | None = None, device: str | None = None, kind: str | None = None) -> None: ...

    def describe_faults(self) -> Any: ...

    def extra(self, cmd: object, req: dict[str, Any]) -> dict[str, Any] | None: ...


def dispatch(face: ControlFace, req: dict[str, Any], addr: Address) -> dict[str, Any]:
    """The reply to one control request; ``ValueError`` (or the face's ``FaultError``) refuses it."""
    cmd = req.get("cmd")
    if cmd == "ping":
        return {"pong": True, "t_ns": time.monotonic_ns()}
    if cmd == "info":
        return face.info()
    if cmd == "status":
        return face.status()
    if cmd == "subscribe_truth":
        if addr not in face.subscribers:
            face.subscribers.append(addr)
        face.send_truth(addr)  # the present instant, at once
        return {"subscribed": True}
    if cmd == "unsubscribe_truth":
        if addr in face.subscribers:
            face.subscribers.remove(addr)
        return {"subscribed": False}
    if cmd == "fault":
        args = {k: v for k, v in req.items() if k not in _NOT_ARGS}
        face.inject(str(req.get("kind", "")), req.get("axis"), req.get("device"), **args)
        return {"faults": face.describe_faults()}
    if cmd == "clear":
        face.clear(req.get("axis"), req.get("device"), req.get("kind"))
        return {"faults": face.describe_faults()}
    reply = face.extra(cmd, req)
    if reply is None:
        raise ValueError(f"unknown control command {cmd!r}")
    return reply
