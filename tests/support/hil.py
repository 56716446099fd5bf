"""What the hardware-in-the-loop tests share about the machine they run on.

CI runs the suite on a shared 2-core virtual machine. There a process is now and then not scheduled
for 20-30 ms: on 2026-12-16 the emulator process sent no SENSOR frame for 23.5 ms and the daemon,
rightly, faulted ``sensor_stale`` against the default 20 ms, in a test about moving both axes. A
real sensor is a device on the bus, not a process on a busy VM, so the product keeps its time-out;
the tests whose subject is not the stale time-out run with a wider one instead, and the tests that
measure stale detection (``test_runtime_hil``'s link loss, the emulator killed) keep the default.
"""

from __future__ import annotations

import socket
import threading
import time

#: 100 ms: four times the longest gap seen in CI, still far under any test's own time-out.
TOLERANT_STALE_TIMEOUT_S = 0.1

#: ``hydrotrack run`` overrides for a daemon whose test is not about ``sensor_stale``.
TOLERANT_STALE = ["--set", f"axis_defaults.safety.stale_timeout_s={TOLERANT_STALE_TIMEOUT_S}"]


class NotifySocket:
    """A stand-in for systemd's notify socket: collects the datagrams the daemon sends, each with the
    CLOCK_MONOTONIC time it was read."""

    def __init__(self, path) -> None:
        self.path = str(path)
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(self.path)
        self.sock.settimeout(0.1)
        self.messages: list[tuple[float, str]] = []
        self._stop = False
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        while not self._stop:
            try:
                data = self.sock.recv(4096)
            except (TimeoutError, OSError):
                continue
            self.messages.append((time.monotonic(), data.decode()))

    def with_key(self, key: str) -> list[str]:
        """The datagrams with a ``key=`` line."""
        return [m for _, m in list(self.messages) if any(line.startswith(key + "=") for line in m.split("\n"))]

    def times(self, key: str, contains: str = "") -> list[float]:
        """When datagrams with a ``key=`` line (containing ``contains``) came."""
        return [t for t, m in list(self.messages)
                if any(line.startswith(key + "=") and contains in line for line in m.split("\n"))]

    def close(self) -> None:
        self._stop = True
        self._t.join(1)
        self.sock.close()
