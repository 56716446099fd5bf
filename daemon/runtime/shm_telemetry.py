"""The telemetry ring in shared memory: the tick writes its row in place, the companion reads it.

The same interface as ``daemon.runtime.telemetry.TelemetryRing`` (``buffer``, ``row_offset``,
``commit``, ``read``, ``anchor``, ``track``, ``backpressure``), so ``ControlLoop._record`` is
unchanged: ``buffer`` is a ``memoryview`` cast to float64 over the segment, an item store as cheap
as the ``array('d')`` one, and ``commit`` adds one int64 store of ``written`` to the header
(``daemon/runtime/shm.py``: why a reader can never see a half-written row).

The row width comes from the pin table (``telemetry.columns``), never a constant: the header
records it with a CRC of the column names, and a reader whose table differs is refused with
``ShmLayoutError`` (a companion from another install).

Header words: magic, version, kind, row_len, capacity, columns CRC, written, the anchor (set flag,
UTC ns, monotonic ns, simulated, pair error ns) and the companion's cursor (lockstep back-pressure;
-1 when it does not track).
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from daemon.runtime.shm import KIND_TELEMETRY, ShmLayoutError, _Segment
from daemon.runtime.telemetry import columns, read_rows

if TYPE_CHECKING:
    from daemon.timing.anchor import TimeAnchor

_ROW_LEN, _CAP, _CRC, _WRITTEN = 3, 4, 5, 6
_A_SET, _A_UTC, _A_MONO, _A_SIM, _A_ERR = 7, 8, 9, 10, 11
_TRACKED = 12
_WORDS = 13


def columns_crc(axes: Sequence[str]) -> int:
    return zlib.crc32(",".join(columns(axes)).encode())


class SharedTelemetryRing:
    """One writer (the tick, in the process that created it), readers in any process."""

    def __init__(self, name: str, axes: Sequence[str], capacity_rows: int = 8192, *, create: bool = False) -> None:
        if create and capacity_rows < 2:
            raise ValueError("capacity_rows must be >= 2")
        self.name = name
        self.axes = tuple(axes)
        self.columns = columns(self.axes)
        self.row_len = len(self.columns)
        crc = columns_crc(self.axes)
        data = 8 * self.row_len * int(capacity_rows) if create else 0
        seg = self._seg = _Segment(name, KIND_TELEMETRY, _WORDS, data, create)
        w = self._w = seg.words
        if create:
            w[_ROW_LEN], w[_CAP], w[_CRC], w[_TRACKED] = self.row_len, int(capacity_rows), crc, -1
        elif w[_ROW_LEN] != self.row_len or w[_CRC] != crc:
            why = (f"shared memory {name}: telemetry rows of {w[_ROW_LEN]} columns (CRC {w[_CRC]:#x}), this "
                   f"program's pin table has {self.row_len} (CRC {crc:#x}) for axes {self.axes}")
            seg.close()
            raise ShmLayoutError(why)
        self.capacity = int(w[_CAP])
        if seg.shm.size < 8 * _WORDS + 8 * self.row_len * self.capacity:
            self._seg.close()
            raise ShmLayoutError(f"shared memory {name}: {seg.shm.size} bytes, less than its header says")
        self._buf = seg.buf[8 * _WORDS: 8 * _WORDS + 8 * self.row_len * self.capacity].cast("d")
        self._readers: dict[str, int] = {}  # in-process lossless readers (a recorder), as TelemetryRing
        self._anchor: TimeAnchor | None = None

    # -- the writer (the tick) ----------------------------------------------------------------------
    @property
    def buffer(self):
        return self._buf

    def row_offset(self) -> int:
        return (self._w[_WRITTEN] % self.capacity) * self.row_len

    def commit(self) -> None:
        self._w[_WRITTEN] += 1  # publish the row: one aligned int64 store after its floats

    @property
    def written(self) -> int:
        return int(self._w[_WRITTEN])

    @property
    def anchor(self) -> TimeAnchor | None:
        if self._anchor is None and self._w[_A_SET]:
            from daemon.timing.anchor import TimeAnchor

            w = self._w
            self._anchor = TimeAnchor(int(w[_A_UTC]), int(w[_A_MONO]), bool(w[_A_SIM]), int(w[_A_ERR]))
        return self._anchor

    @anchor.setter
    def anchor(self, value: TimeAnchor | None) -> None:
        w = self._w
        if value is None:
            w[_A_SET] = 0
            self._anchor = None
            return
        w[_A_UTC], w[_A_MONO], w[_A_SIM], w[_A_ERR] = value.utc_ns, value.mono_ns, int(value.simulated), \
            value.pair_error_ns
        w[_A_SET] = 1  # last: a reader sees a whole anchor or none
        self._anchor = value

    # -- lockstep back-pressure ---------------------------------------------------------------------
    def track(self, reader: str, cursor: int | None) -> None:
        """As ``TelemetryRing.track``. A reader in another process (the companion) is one shared
        cursor in the header; in-process readers are kept here."""
        if self._seg.owner:
            if cursor is None:
                self._readers.pop(reader, None)
            else:
                self._readers[reader] = cursor
        else:
            self._w[_TRACKED] = -1 if cursor is None else cursor

    def clear_remote(self) -> None:
        """The companion died: its cursor no longer holds a lockstep loop back."""
        self._w[_TRACKED] = -1

    def backpressure(self) -> bool:
        cursors = list(self._readers.values())
        remote = int(self._w[_TRACKED])
        if remote >= 0:
            cursors.append(remote)
        return bool(cursors) and self.written - min(cursors) > (3 * self.capacity) // 4

    # -- readers ------------------------------------------------------------------------------------
    def read(self, cursor: int, max_rows: int | None = None) -> tuple[np.ndarray, int, int]:
        """As ``TelemetryRing.read``: rows since ``cursor`` (a copy), the new cursor, rows lost."""
        return read_rows(self, cursor, max_rows)

    def close(self) -> None:
        try:
            self._buf.release()
        except (AttributeError, ValueError, BufferError):
            pass
        self._seg.close()
