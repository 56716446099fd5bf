"""Start ``hydrotrack run`` as a separate process (HIL tests, benchmarks, the soak run, the demo).

``daemon_process(config, socket)`` is a context manager like ``emulator_process``: it starts the
daemon with JSON-line logs on stderr, collects them in a thread (``DaemonProcess.logs``), waits
for the ``ready`` event (or the process's exit) with a time-out, and on exit always stops it:
SIGTERM, then SIGKILL if it has not exited within ``stop_timeout_s``.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from daemon.runtime.control_socket import request


class DaemonProcessError(RuntimeError):
    pass


@dataclass
class DaemonProcess:
    proc: subprocess.Popen
    socket_path: Path
    logs: list[dict[str, Any]] = field(default_factory=list)
    raw: list[str] = field(default_factory=list)
    _cond: threading.Condition = field(default_factory=threading.Condition)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def request(self, cmd: str, timeout_s: float = 5.0, **fields: Any) -> dict[str, Any]:
        return request(self.socket_path, {"cmd": cmd, **fields}, timeout_s)

    def _reader(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            text = line.decode(errors="replace").rstrip("\n")
            with self._cond:
                self.raw.append(text)
                try:
                    obj = json.loads(text)
                    if isinstance(obj, dict):
                        self.logs.append(obj)
                except ValueError:
                    pass
                self._cond.notify_all()
        with self._cond:
            self._cond.notify_all()

    def wait_log(self, event: str, timeout_s: float, where: Callable[[dict], bool] | None = None,
                 start: int = 0) -> dict[str, Any]:
        """The first log line with ``event`` (and ``where``) at index >= ``start``; raises on time-out."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            i = start
            while True:
                while i < len(self.logs):
                    obj = self.logs[i]
                    i += 1
                    if obj.get("event") == event and (where is None or where(obj)):
                        return obj
                left = deadline - time.monotonic()
                if left <= 0 or (self.proc.poll() is not None and i >= len(self.logs)):
                    tail = "\n".join(self.raw[-15:])
                    raise DaemonProcessError(f"no {event!r} log line within {timeout_s} s "
                                             f"(rc {self.proc.poll()}); last lines:\n{tail}")
                self._cond.wait(min(left, 0.05))

    def events(self, event: str) -> list[dict[str, Any]]:
        with self._cond:
            return [o for o in self.logs if o.get("event") == event]

    def stop(self, timeout_s: float = 10.0) -> int:
        """SIGTERM and wait for the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5.0)
            raise DaemonProcessError(f"daemon did not exit within {timeout_s} s of SIGTERM") from None


def stop_process(proc: subprocess.Popen, timeout_s: float) -> None:
    """SIGTERM a child we started and wait ``timeout_s`` for it; SIGKILL it if it is still there."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5.0)


def run_args(config: Path | str, socket_path: Path | str, extra: Sequence[str] = (),
             python: str = sys.executable) -> list[str]:
    return [python, "-m", "daemon.cli", "run", "--config", str(config), "--socket", str(socket_path), *extra]


@contextlib.contextmanager
def daemon_process(config: Path | str, socket_path: Path | str, *, extra: Sequence[str] = (),
                   env: Mapping[str, str] | None = None, wait_ready: bool = True, start_timeout_s: float = 20.0,
                   stop_timeout_s: float = 10.0, lock_dir: Path | str | None = None) -> Iterator[DaemonProcess]:
    """``lock_dir``: the instance locks' directory (``loop.lock_dir``); default ``locks/`` beside the
    socket, so daemons of one test (one socket directory) exclude each other as on a machine, and
    test runs side by side on one computer (same machine name) do not."""
    repo = Path(__file__).resolve().parents[2]
    e = dict(os.environ)
    e.pop("NOTIFY_SOCKET", None)
    e.pop("WATCHDOG_USEC", None)
    e.update(env or {})
    e["PYTHONPATH"] = os.pathsep.join(p for p in (str(repo), e.get("PYTHONPATH", "")) if p)
    e.setdefault("PYTHONUNBUFFERED", "1")
    locks = Path(lock_dir) if lock_dir is not None else Path(socket_path).parent / "locks"
    extra = ["--set", f"loop.lock_dir={json.dumps(str(locks))}", *extra]  # first: an explicit --set wins
    proc = subprocess.Popen(run_args(config, socket_path, extra), stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=e)
    dp = DaemonProcess(proc, Path(socket_path))
    reader = threading.Thread(target=dp._reader, name="daemon-log-reader", daemon=True)
    reader.start()
    try:
        if wait_ready:
            dp.wait_log("ready", start_timeout_s)
        yield dp
    finally:
        stop_process(proc, stop_timeout_s)
        reader.join(2.0)
