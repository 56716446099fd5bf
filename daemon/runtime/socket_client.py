"""The control socket behind the same client face as Zenoh's ``DaemonClient`` (``--via socket``).

``status``, ``command`` and ``send_target`` answer as ``daemon.net.client.DaemonClient`` does, so the
verbs of ``daemon/net/cli.py`` print and exit the same whichever way they reached the daemon. Both
stay because they serve different people: Zenoh is the vision computer's and the plant network's
interface (and the only one with telemetry and events); the socket is the technician's at the
machine, works with the network down and is guarded by file permissions instead of an ACL.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any


class SocketUnreachable(Exception):
    """No daemon listens on the control socket (the message names the path and why)."""


class SocketClient:
    def __init__(self, path: Path, timeout_s: float = 5.0) -> None:
        self.path = Path(path)
        self.timeout_s = timeout_s

    def _request(self, obj: dict[str, Any]) -> dict[str, Any]:
        from daemon.runtime.control_socket import request

        try:
            return request(self.path, obj, self.timeout_s)
        except (OSError, ValueError) as err:  # ValueError: a reply cut short (the daemon stopping)
            raise SocketUnreachable(f"no daemon at {self.path}: {err}") from None

    def status(self) -> dict[str, Any]:
        reply = self._request({"cmd": "status"})
        reply.pop("ok", None)
        return reply

    def command(self, name: str, args: Mapping[str, Any] | None = None) -> dict[str, Any]:
        return self._request({"cmd": name, **dict(args or {})})

    def send_target(self, target: Mapping[str, Any], timeout_s: float | None = None) -> dict[str, Any]:
        """A target ``{"id", "<axis>_m", "move_time_s"}`` as the socket's ``move``; the answer in the
        Zenoh target answer's shape (``accepted``, ``reason``, ``planned_duration_s``)."""
        positions = {k[:-2]: v for k, v in target.items() if k.endswith("_m")}
        req: dict[str, Any] = {"cmd": "move", "id": target.get("id"), "positions_m": positions}
        if target.get("move_time_s") is not None:
            req["move_time_s"] = target["move_time_s"]
        reply = self._request(req)
        out = {"id": target.get("id"), "accepted": bool(reply.get("ok")), "replanned": bool(reply.get("replanned")),
               "planned_duration_s": reply.get("planned_duration_s") or 0.0}
        if not reply.get("ok"):
            out.update(code="rejected", reason=reply.get("error"))
        return out

    def close(self) -> None:
        pass
