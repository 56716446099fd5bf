"""The systemd notify protocol (sd_notify(3), sd_watchdog_enabled(3)), with no dependency.

The protocol is one AF_UNIX SOCK_DGRAM datagram of newline-separated ``KEY=VALUE`` lines sent to the
socket named in $NOTIFY_SOCKET (a filesystem path, or an abstract name written with a leading '@').
That is about thirty lines, so we write them instead of depending on a package: systemd-python
needs the libsystemd headers and a C compiler to build (no wheels), and the small pure-Python
packages raise or silently swallow errors where we want counted failures and a pre-encoded
watchdog datagram.

Rules this module keeps:
- It never raises into the caller. A daemon that drives hydraulics must not die because systemd is
  absent, restarting, or its socket is full; a failed send increments ``failures`` (and keeps the
  exception in ``last_error``) so the status page can show it.
- Sends are non-blocking: if the manager's queue is full we drop the datagram and count it.
- ``watchdog()`` sends a datagram encoded once, at construction. It is meant for the loop's
  supervisor thread, which pings at half of ``watchdog_interval_s()`` and only while the loop's tick
  counter is advancing, so the systemd watchdog vouches for the loop and not just for the
  supervisor. The 1 kHz tick itself never calls into this module: a syscall to a non-RT process
  does not belong on the control path (docs/architecture.md, "What stays off the tick").
- The environment is read once, at construction (optionally removed from os.environ, as
  sd_notify's ``unset_environment`` does, so that child processes such as a locally spawned plant
  emulator do not inherit NOTIFY_SOCKET).
- Several threads may send (sendto() of one datagram is atomic); the counters are diagnostics and
  take no lock, so concurrent senders could in principle lose an increment.
"""

from __future__ import annotations

import os
import socket
import time
from collections.abc import Mapping

_ENV_KEYS = ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID")
_WATCHDOG = b"WATCHDOG=1"
_WATCHDOG_TRIGGER = b"WATCHDOG=trigger"
_READY = b"READY=1"
_STOPPING = b"STOPPING=1"


def _socket_address(value: str | None) -> str | bytes | None:
    """The sendto() address for a $NOTIFY_SOCKET value, or None if we cannot use it.

    '@name' is Linux's abstract namespace, written with a leading NUL byte. Only absolute paths
    count as filesystem sockets (sd_notify ignores anything else); newer systemd also passes
    'vsock:CID:PORT' for VMs, which a controller on real hardware never sees, so it is unsupported.
    """
    if not value:
        return None
    if value.startswith("@"):
        return b"\0" + value[1:].encode()
    if value.startswith("/"):
        return value
    return None


class Notifier:
    """Sends readiness, status, watchdog and stop notifications to the service manager."""

    def __init__(self, environ: Mapping[str, str] | None = None, *, unset_environment: bool = False) -> None:
        env = os.environ if environ is None else environ
        self._notify_socket = env.get("NOTIFY_SOCKET")
        self._watchdog_usec = env.get("WATCHDOG_USEC")
        self._watchdog_pid = env.get("WATCHDOG_PID")
        if unset_environment:
            for key in _ENV_KEYS:
                os.environ.pop(key, None)
        self._address = _socket_address(self._notify_socket)
        self._sock: socket.socket | None = None
        self.sent = 0
        self.failures = 0
        self.last_error: BaseException | None = None

    @property
    def enabled(self) -> bool:
        """True if a usable $NOTIFY_SOCKET was set (we run under systemd with Type=notify)."""
        return self._address is not None

    # -- the notifications the daemon sends ---------------------------------------------------------

    def ready(self, status: str | None = None) -> bool:
        """Start-up is complete: HAL configured, axes in a safe state, loop running."""
        if status is None:
            return self._send_bytes(_READY)
        return self._send_bytes(_READY + b"\n" + _encode("STATUS", status))

    def status(self, text: str) -> bool:
        """A one-line human status shown by `systemctl status`."""
        return self._send_bytes(_encode("STATUS", text))

    def watchdog(self) -> bool:
        """Keep-alive ping; cheap (pre-encoded bytes). Supervisor thread only, never the tick."""
        return self._send_bytes(_WATCHDOG)

    def watchdog_trigger(self) -> bool:
        """Tell systemd we are wedged now, instead of letting WatchdogSec run out (systemd >= 243)."""
        return self._send_bytes(_WATCHDOG_TRIGGER)

    def stopping(self) -> bool:
        """Shutdown has begun (controlled stop of moving axes); systemd's stop timeout runs from now."""
        return self._send_bytes(_STOPPING)

    def reloading(self) -> bool:
        """A configuration reload has begun; send ``ready()`` when it is done.

        MONOTONIC_USEC is required by Type=notify-reload (systemd >= 253) and harmless otherwise.
        """
        usec = time.clock_gettime_ns(time.CLOCK_MONOTONIC) // 1000
        return self.send(RELOADING=1, MONOTONIC_USEC=usec)

    def send(self, **fields: object) -> bool:
        """Send arbitrary fields, e.g. ``send(STATUS="homing", EXTEND_TIMEOUT_USEC=5_000_000)``.

        Values are str()-ed (booleans as 1/0); newlines in a value become spaces, since a newline
        would start a new, bogus field. Returns True if the datagram was handed to the kernel.
        """
        if not fields:
            return False
        return self._send_bytes(b"\n".join(_encode(key, value) for key, value in fields.items()))

    # -- the watchdog environment -------------------------------------------------------------------

    def watchdog_interval_s(self) -> float | None:
        """The watchdog timeout systemd expects pings within, or None if it is not enabled for us.

        As sd_watchdog_enabled(3): WATCHDOG_USEC must be a positive integer, and if WATCHDOG_PID is
        set it must be our PID (after a fork, the child is not the supervised process). Ping at
        half of this interval, as that page recommends.
        """
        try:
            usec = int(self._watchdog_usec or "")
            if usec <= 0:
                return None
            if self._watchdog_pid is not None and int(self._watchdog_pid) != os.getpid():
                return None
        except ValueError:
            return None
        return usec / 1e6

    # -- plumbing -----------------------------------------------------------------------------------

    def close(self) -> None:
        """Close the socket (sending again reopens it)."""
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def _send_bytes(self, data: bytes) -> bool:
        if self._address is None:
            return False  # not under systemd: nothing to do, and not a failure
        # Catch everything: a notification is advisory, and an exception here would propagate
        # into the supervisor that keeps the axes safe.
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                self._sock.setblocking(False)
            # Address every datagram (no connect()): if systemd re-creates its socket
            # (daemon-reexec) the next send finds the new one.
            self._sock.sendto(data, self._address)
        except Exception as exc:  # noqa: BLE001 - see above
            self.failures += 1
            self.last_error = exc
            return False
        self.sent += 1
        return True

    def __repr__(self) -> str:
        return (f"Notifier(socket={self._notify_socket!r}, enabled={self.enabled}, "
                f"sent={self.sent}, failures={self.failures})")


def _encode(key: str, value: object) -> bytes:
    if isinstance(value, bool):
        value = int(value)
    text = str(value).replace("\r", " ").replace("\n", " ")
    return f"{key}={text}".encode()
