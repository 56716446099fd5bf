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
import selectors
import socket
import threading
import time
from pathlib import Path
from typing import Any

from daemon.config import DaemonConfig
from daemon.runtime import requests
from daemon.runtime.api import TargetRequest
from daemon.runtime.targets import TargetValidator

MAX_REQUEST_BYTES = 64 * 1024
_POLL_S = 0.2  # longest select() wait: how soon close() is noticed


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
    return requests.move_request(TargetValidator.from_config(cfg), req)


class _Conn:
    """One client of the selector loop: its buffers and the time by which it must make progress."""

    __slots__ = ("sock", "inbuf", "outbuf", "deadline_s", "close_after_write")

    def __init__(self, sock: socket.socket, deadline_s: float) -> None:
        self.sock = sock
        self.inbuf = bytearray()
        self.outbuf = bytearray()
        self.deadline_s = deadline_s
        self.close_after_write = False


class ControlServer:
    """The control socket, served by one thread: a ``selectors`` loop over every connection.

    Why not a thread per connection: every thread maps a stack (8 MB by default), and under
    ``mlockall(MCL_FUTURE)`` that stack was locked too: 200 idle clients locked 1.6 GB and the
    axes faulted (issue 10, defect 3). Here a connection costs a ``_Conn`` and at most
    ``MAX_REQUEST_BYTES + 1`` bytes of input, whatever the clients do:

    * at most ``loop.control_max_connections`` are open; the next one gets one error line and is
      closed at once;
    * a line is refused as soon as more than ``MAX_REQUEST_BYTES`` arrived without its newline (we
      never read past that), with one error line, and the connection is closed;
    * a client that has not completed a request, or not taken its reply, within
      ``loop.control_idle_timeout_s`` of connecting or of its previous reply gets one error line
      and is closed: a slow sender cannot hold a slot for ever;
    * while a reply waits to be sent nothing more is read from that client (its own back-pressure:
      a client that never reads cannot make us buffer replies).

    Requests are answered one at a time by ``handle_request`` on this thread (each takes at most
    about the loop's reply time-out): a maintenance channel needs no concurrency, and serialised
    requests cannot race each other at the loop.
    """

    def __init__(self, path: Path, handle, cfg: DaemonConfig, log, *, max_connections: int | None = None,
                 idle_timeout_s: float | None = None) -> None:
        self.path = Path(path)
        self.handle = handle
        self.cfg = cfg
        self.log = log
        self._validator = TargetValidator.from_config(cfg)  # the Zenoh face's target rules, built once
        self._axes = tuple(cfg.axes)
        self.max_connections = int(cfg.loop.control_max_connections if max_connections is None else max_connections)
        self.idle_timeout_s = float(cfg.loop.control_idle_timeout_s if idle_timeout_s is None else idle_timeout_s)
        self._sock: socket.socket | None = None
        self._sel: selectors.BaseSelector | None = None
        self._conns: dict[socket.socket, _Conn] = {}
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._bound = False  # we created the path: only then do we remove it on close
        self.counters = {"accepted": 0, "refused_full": 0, "refused_too_long": 0, "timed_out": 0, "requests": 0,
                         "bytes_in": 0}

    def start(self) -> None:
        """Bind and serve. The caller holds the instance lock of this path
        (``daemon/runtime/instance_lock.py``); only then may a leftover socket file be removed, and
        even then not one that a process still serves."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.exists() or self.path.is_symlink():
            if _someone_listens(self.path):
                raise OSError(f"control socket {self.path} is served by another process; not replacing it")
            self.path.unlink()  # a stale socket of a previous run (systemd removes its own)
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            s.bind(str(self.path))
            self._bound = True
            os.chmod(self.path, 0o660)
            s.listen(max(8, self.max_connections))
            s.setblocking(False)
        except OSError:
            s.close()
            raise
        self._sock = s
        self._sel = selectors.DefaultSelector()
        self._sel.register(s, selectors.EVENT_READ, None)
        self._thread = threading.Thread(target=self._serve, name="hydrotrack-ctl", daemon=True)
        self._thread.start()

    @property
    def open_connections(self) -> int:
        return len(self._conns)

    # -- the selector loop ---------------------------------------------------------------------------
    def _serve(self) -> None:
        sel = self._sel
        assert sel is not None
        while not self._stop.is_set():
            timeout = _POLL_S
            if self._conns:
                timeout = min(timeout, max(min(c.deadline_s for c in self._conns.values()) - time.monotonic(), 0.0))
            for key, mask in sel.select(timeout):
                if key.data is None:
                    self._accept()
                    continue
                conn: _Conn = key.data
                if conn.sock not in self._conns:
                    continue  # dropped earlier in this round
                if mask & selectors.EVENT_WRITE:
                    self._on_writable(conn)
                elif mask & selectors.EVENT_READ:
                    self._on_readable(conn)
            self._expire(time.monotonic())

    def _accept(self) -> None:
        assert self._sock is not None and self._sel is not None
        while True:
            try:
                sock, _ = self._sock.accept()
            except OSError:  # BlockingIOError: none left; anything else: try again next round
                return
            sock.setblocking(False)
            if len(self._conns) >= self.max_connections:
                self.counters["refused_full"] += 1
                _last_words(sock, {"ok": False, "error": f"too many control connections ({self.max_connections} "
                                                         "open, loop.control_max_connections); try again later"})
                continue
            self.counters["accepted"] += 1
            conn = _Conn(sock, time.monotonic() + self.idle_timeout_s)
            self._conns[sock] = conn
            self._sel.register(sock, selectors.EVENT_READ, conn)

    def _on_readable(self, conn: _Conn) -> None:
        want = MAX_REQUEST_BYTES + 1 - len(conn.inbuf)  # never hold more than one too-long line
        try:
            chunk = conn.sock.recv(max(want, 1))
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self._drop(conn)
            return
        if not chunk:
            self._drop(conn)  # the client closed (a request without its newline is not answered)
            return
        self.counters["bytes_in"] += len(chunk)
        conn.inbuf += chunk
        self._take_request(conn)

    def _take_request(self, conn: _Conn) -> None:
        """Answer the first complete line in the buffer, or refuse one that is already too long."""
        i = conn.inbuf.find(b"\n")
        if i < 0 and len(conn.inbuf) <= MAX_REQUEST_BYTES:
            return  # not complete yet
        if i < 0 or i + 1 > MAX_REQUEST_BYTES:
            self.counters["refused_too_long"] += 1
            conn.inbuf.clear()
            self._send(conn, _line({"ok": False, "error": f"request larger than {MAX_REQUEST_BYTES} bytes; "
                                                          "connection closed"}), close=True)
            return
        line = bytes(conn.inbuf[:i + 1])
        del conn.inbuf[:i + 1]
        self.counters["requests"] += 1
        try:
            reply = _line(self.handle_request(line))
        except Exception as err:  # noqa: BLE001 - one bad request must not stop the channel
            reply = _line({"ok": False, "error": f"internal error: {type(err).__name__}: {err}"})
        self._send(conn, reply, close=False)

    def _send(self, conn: _Conn, data: bytes, close: bool) -> None:
        conn.outbuf += data
        conn.close_after_write = conn.close_after_write or close
        assert self._sel is not None
        self._sel.modify(conn.sock, selectors.EVENT_WRITE, conn)  # and stop reading until it is taken
        self._on_writable(conn)

    def _on_writable(self, conn: _Conn) -> None:
        if conn.outbuf:
            try:
                n = conn.sock.send(conn.outbuf)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self._drop(conn)
                return
            del conn.outbuf[:n]
            if conn.outbuf:
                return
        if conn.close_after_write:
            self._drop(conn)
            return
        # Reply taken: the next request has a fresh deadline; a pipelined one may be buffered already.
        conn.deadline_s = time.monotonic() + self.idle_timeout_s
        assert self._sel is not None
        self._sel.modify(conn.sock, selectors.EVENT_READ, conn)
        if b"\n" in conn.inbuf:
            self._take_request(conn)

    def _expire(self, now: float) -> None:
        for conn in [c for c in self._conns.values() if c.deadline_s <= now]:
            self.counters["timed_out"] += 1
            self._drop(conn, close=False)
            _last_words(conn.sock, {"ok": False, "error": f"no complete request within {self.idle_timeout_s:g} s "
                                                          "(loop.control_idle_timeout_s); connection closed"})

    def _drop(self, conn: _Conn, close: bool = True) -> None:
        if self._conns.pop(conn.sock, None) is not None and self._sel is not None:
            try:
                self._sel.unregister(conn.sock)
            except (KeyError, ValueError):
                pass
        if close:
            conn.sock.close()

    def handle_request(self, line: bytes) -> dict[str, Any]:
        """The reply to one request line; never raises (``requests.handle_line``)."""
        return requests.handle_line(line, self.handle, self._validator, self._axes, self.log)

    def close(self) -> None:
        """Stop serving; remove the socket file only if this server created it (it never removes a
        path it did not bind: another instance's socket stays)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2 * _POLL_S + 1.0)
        for conn in list(self._conns.values()):
            self._drop(conn)
        if self._sel is not None:
            self._sel.close()
        if self._sock is not None:
            self._sock.close()
        if self._bound:
            self._bound = False
            try:
                self.path.unlink()
            except FileNotFoundError:
                pass


def _line(obj: dict[str, Any]) -> bytes:
    try:
        return json.dumps(obj).encode() + b"\n"
    except (TypeError, ValueError) as err:
        return json.dumps({"ok": False, "error": f"reply not serialisable: {err}"}).encode() + b"\n"


def _last_words(sock: socket.socket, obj: dict[str, Any]) -> None:
    """One error line to a client we are dropping, without blocking (a full buffer loses it), then close."""
    try:
        sock.send(_line(obj))
    except OSError:
        pass
    sock.close()


def _someone_listens(path: Path) -> bool:
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(0.5)
        try:
            s.connect(str(path))
        except OSError:
            return False
        return True


def read_line(s: socket.socket) -> bytes:
    """Bytes up to and including the first newline, or what came before the peer closed."""
    buf = b""
    while not buf.endswith(b"\n"):
        chunk = s.recv(65536)
        if not chunk:
            break
        buf += chunk
    return buf


def request(path: Path | str, obj: dict[str, Any], timeout_s: float = 5.0) -> dict[str, Any]:
    """One request to a running daemon's control socket (raises OSError when none listens)."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(timeout_s)
        s.connect(str(path))
        try:
            s.sendall(json.dumps(obj).encode() + b"\n")
        except (BrokenPipeError, ConnectionResetError):
            pass  # refused (too many clients): its one-line reason may still be there to read
        buf = read_line(s)
    if not buf:
        raise ConnectionError(f"the daemon at {path} closed the connection without a reply")
    return json.loads(buf)
