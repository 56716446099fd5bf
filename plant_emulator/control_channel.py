"""Client side of the emulator's control channel (CONTROL frames of ``hal.wire``, JSON payloads).

Used by ``hydrotrack-emulator fault|status|ping`` and by tests. One request, one reply, on a fresh
UDP socket; the emulator answers control requests from any address on its single port.
"""

from __future__ import annotations

import itertools
import socket
import time
from typing import Any

from hal import wire

_ids = itertools.count(1)


class ControlError(RuntimeError):
    """The emulator did not answer in time, or answered ``ok: false``."""


def request(host: str, port: int, cmd: str, timeout_s: float = 1.0, **fields: Any) -> dict[str, Any]:
    """Send ``{"cmd": cmd, **fields}`` and return the reply object; raises ``ControlError``."""
    rid = next(_ids)
    msg = wire.pack_control({"id": rid, "cmd": cmd, **fields})
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.connect((host, port))
        deadline = time.monotonic() + timeout_s
        s.send(msg)
        buf = bytearray(wire.MAX_DATAGRAM)
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise ControlError(f"no reply to {cmd!r} from emulator at {host}:{port} within {timeout_s} s")
            s.settimeout(left)
            try:
                n = s.recv_into(buf)
            except TimeoutError:
                continue
            except ConnectionRefusedError:
                raise ControlError(f"no emulator listening at {host}:{port}") from None
            try:
                if wire.validate(buf, n) != wire.CONTROL_REPLY:
                    continue
                reply = wire.unpack_control(buf, n)
            except wire.WireError:
                continue
            if reply.get("id") != rid:
                continue
            if not reply.get("ok", False):
                raise ControlError(f"emulator refused {cmd!r}: {reply.get('error', 'unknown error')}")
            return reply
