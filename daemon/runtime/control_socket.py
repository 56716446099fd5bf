"""The local control socket: a maintenance channel to a running daemon on the same computer.

One JSON object per line in, one per line out, over a Unix stream socket (mode 0660, so only the
daemon's user and group may command the axes). It reaches the same ``RuntimeHandle`` methods as
the network face, and works when the network does not: a technician at the machine can always
``hydrotrack ctl status`` / ``enable`` / ``disable`` / ``reset``.

Requests: ``{"cmd": "status"}``; ``{"cmd": "enable"|"disable"|"reset", "axis": "x"}`` (axis
optional: every axis); ``{"cmd": "controller", "kind": "pd"|"afc"}``; ``{"cmd": "gains"}``;
``{"cmd": "config"}``; ``{"cmd": "move", "id": "...", "positions_m": {"x": 0.12}, "move_time_s": ...}``.
A line is decoded, checked and dispatched by ``daemon.runtime.requests.handle_line`` (the same
decoder and rules as the Zenoh face); this module only moves lines.
"""

from __future__ import annotations

import json
import os
import socket
import threading
from pathlib import Path
from typing import Any

from daemon.config import DaemonConfig
from daemon.runtime.api import TargetRequest

MAX_REQUEST_BYTES = 64 * 1024


def default_socket_path(cfg: DaemonConfig) -> Path:
    if cfg.loop.control_socket:
        return Path(cfg.loop.control_socket)
    runtime_dir = os.environ.get("RUNTIME_DIRECTORY")  # systemd RuntimeDirectory=
    if runtime_dir:
        return Path(runtime_dir.split(":")[0]) / "control.sock"
    return Path(f"/tmp/hydrotrack-{cfg.machine}.sock")


def move_request(cfg: DaemonConfig, req: dict[str, Any]) -> TargetRequest | str:
    """A ``move`` request (``positions_m: {axis: metres}``) to a ``TargetRequest``, or the reason
    it is refused (``daemon.runtime.requests.move_request``: a Zenoh target's validator)."""
    from daemon.net.targets import TargetValidator
    from daemon.runtime import requests

    return requests.move_request(TargetValidator.from_config(cfg), req)


class ControlServer:
    def __init__(self, path: Path, handle, cfg: DaemonConfig, log) -> None:
        self.path = Path(path)
        self.handle = handle
        self.cfg = cfg
        self.log = log
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    def start(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.exists():
            self.path.unlink()  # a stale socket of a previous run (systemd removes its own)
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.bind(str(self.path))
        os.chmod(self.path, 0o660)
        s.listen(8)
        s.settimeout(0.2)
        self._sock = s
        self._thread = threading.Thread(target=self._serve, name="hydrotrack-ctl", daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        assert self._sock is not None
        while not self._stop.is_set():
            try:
                conn, _ = self._sock.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            threading.Thread(target=self._client, args=(conn,), name="hydrotrack-ctl-client", daemon=True).start()

    def _client(self, conn: socket.socket) -> None:
        with conn, conn.makefile("rwb") as f:
            conn.settimeout(30.0)
            try:
                for line in f:
                    if len(line) > MAX_REQUEST_BYTES:
                        reply = {"ok": False, "error": f"request larger than {MAX_REQUEST_BYTES} bytes"}
                    else:
                        reply = self.handle_request(line)
                    f.write(json.dumps(reply).encode() + b"\n")
                    f.flush()
            except (OSError, TimeoutError):
                return

    def handle_request(self, line: bytes) -> dict[str, Any]:
        """The reply to one request line; never raises (``requests.handle_line``)."""
        from daemon.net.targets import TargetValidator
        from daemon.runtime import requests

        validator = getattr(self, "_validator", None)
        if validator is None:
            validator = self._validator = TargetValidator.from_config(self.cfg)
        return requests.handle_line(line, self.handle, validator, tuple(self.cfg.axes), self.log)

    def close(self) -> None:
        self._stop.set()
        if self._sock is not None:
            self._sock.close()
        if self._thread is not None:
            self._thread.join(1.0)
        try:
            self.path.unlink()
        except FileNotFoundError:
            pass


def request(path: Path | str, obj: dict[str, Any], timeout_s: float = 5.0) -> dict[str, Any]:
    """One request to a running daemon's control socket (raises OSError when none listens)."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(timeout_s)
        s.connect(str(path))
        s.sendall(json.dumps(obj).encode() + b"\n")
        buf = b""
        while not buf.endswith(b"\n"):
            chunk = s.recv(65536)
            if not chunk:
                break
            buf += chunk
    return json.loads(buf)
