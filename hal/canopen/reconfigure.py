"""Bring a rebooted device back: its start-up SDO plan again, from the tick, one request at a time.

A CANopen device that reboots (power glitch, watchdog, NMT reset) announces it with its boot-up
message (0x700 + node id, one byte 0x00) and is then PRE-OPERATIONAL with its power-on
configuration: no PDO mapping of ours, no heartbeat, no RPDO deadline. Its axis faults at once
(``supervision.py``: "rebooted", latched). To let a ``reset`` bring the axis back, the backend runs
the device's start-up plan again (``startup.plan``, the same steps as at ``open()``), checks it is
the same device with the same settings (identity, measuring step, rated current: every value read
at start-up must read the same), then starts it (NMT start) and its supervision afresh.

It cannot block: the tick owns the bus. So this is a small state machine stepped by ``read()``:
one expedited SDO request outstanding, its response dispatched by the backend's receive path, the
next request sent in the same ``read()``. Every object of the plan is at most 4 bytes, so expedited
transfers suffice (a device answering with a segmented transfer fails the re-configuration with
that reason). A response not in ``timeout_s`` fails it too. A failure keeps the axis faulted with
the reason; the next boot-up message starts over.
"""

from __future__ import annotations

import struct
from collections.abc import Mapping, Sequence

from hal.canopen import protocol as P
from hal.canopen.sdo import ABORT_READ_ONLY, SdoAbortedError, abort_text
from hal.canopen.startup import _MISSING, READ, SET, WRITE, SdoStep

_ABORT = struct.Struct("<BHBI")
_HEAD = struct.Struct("<BHB")
_DOWNLOAD_CS = {1: 0x2F, 2: 0x2B, 3: 0x27, 4: 0x23}  # initiate download, expedited, size indicated
_UPLOAD_REQUEST = 0x40
_DOWNLOAD_RESPONSE = 0x60
_ABORT_CS = 0x80


class Reconfigure:
    """One device's re-configuration; ``step(now)`` from the tick, ``on_response(data)`` on its SDO reply."""

    __slots__ = ("label", "node_id", "steps", "expected", "timeout_s", "results", "index", "waiting",
                 "deadline_s", "upload_instead", "error", "done")

    def __init__(self, label: str, node_id: int, steps: Sequence[SdoStep], expected: Mapping[str, int | float],
                 timeout_s: float) -> None:
        self.label = label
        self.node_id = node_id
        self.steps = tuple(steps)
        self.expected = dict(expected)  # what start-up read: the rebooted device must read the same
        self.timeout_s = timeout_s
        self.results: dict[str, int | float] = {}
        self.index = 0
        self.waiting = False
        self.deadline_s = 0.0
        self.upload_instead = False  # a SET whose object is read-only: read it and compare instead
        self.error = ""
        self.done = False

    @property
    def failed(self) -> bool:
        return bool(self.error)

    def step(self, now_s: float) -> bytes | None:
        """The next request to send (8 bytes to 0x600 + node id), or None (waiting, done, failed)."""
        if self.done or self.error:
            return None
        if self.waiting:
            if now_s > self.deadline_s:
                self._fail(f"no SDO response within {self.timeout_s * 1e3:.0f} ms")
            return None
        if self.index >= len(self.steps):
            self._finish()
            return None
        s = self.steps[self.index]
        self.waiting = True
        self.deadline_s = now_s + self.timeout_s
        if s.op in (WRITE, SET) and not self.upload_instead:
            value = struct.pack("<" + s.fmt, s.value)
            return _HEAD.pack(_DOWNLOAD_CS[len(value)], s.index, s.subindex) + value.ljust(4, b"\0")
        return _HEAD.pack(_UPLOAD_REQUEST, s.index, s.subindex) + bytes(4)

    def on_response(self, data: bytes | bytearray) -> None:
        if not self.waiting or self.done or self.error:
            return
        if len(data) != 8:
            self._fail(f"SDO response of {len(data)} bytes")
            return
        s = self.steps[self.index]
        cs, index, subindex = _HEAD.unpack_from(data)
        if (index, subindex) != (s.index, s.subindex):
            return  # a late answer to something else: not ours
        self.waiting = False
        if cs == _ABORT_CS:
            code = _ABORT.unpack_from(data)[3]
            if s.op == SET and code == ABORT_READ_ONLY and not self.upload_instead:
                self.upload_instead = True  # as startup.run: a read-only object must hold the value
                return
            if s.optional and code in _MISSING:
                self._next()
                return
            self._fail(f"{s.what}: {abort_text(SdoAbortedError(code))}")
            return
        if s.op in (WRITE, SET) and not self.upload_instead:
            if cs != _DOWNLOAD_RESPONSE:
                self._fail(f"{s.what}: unexpected SDO response 0x{cs:02X} to a download")
                return
            self._next()
            return
        if cs & 0xE0 != 0x40 or not cs & 0x02:
            self._fail(f"{s.what}: not an expedited upload response (0x{cs:02X})")
            return
        size = struct.calcsize("<" + s.fmt)
        n = 4 - ((cs >> 2) & 3) if cs & 0x01 else 4
        if n < size:
            self._fail(f"{s.what}: {n} bytes, expected {size}")
            return
        got = struct.unpack_from("<" + s.fmt, data, 4)[0]
        if s.op == READ:
            self.results[s.key] = got
        else:  # EXPECT, or a read-only SET
            ok = ((got & s.mask) == (s.value & s.mask)) if isinstance(got, int) and isinstance(s.value, int) \
                else got == s.value
            if not ok:
                self._fail(f"{s.what}: device has {got!r}, expected {s.value!r}")
                return
        self._next()

    def _next(self) -> None:
        self.index += 1
        self.upload_instead = False

    def _finish(self) -> None:
        for key, want in self.expected.items():
            if key in self.results and self.results[key] != want:
                self._fail(f"{key} reads {self.results[key]!r} after the reboot, {want!r} at start-up: "
                           "not the same device or not the same settings")
                return
        self.done = True

    def _fail(self, reason: str) -> None:
        self.waiting = False
        self.error = reason


def start_frame(node_id: int) -> bytes:
    """NMT start of one node (to COB-ID 0)."""
    return bytes([P.NMT_START, node_id])
