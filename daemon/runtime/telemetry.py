"""Per-tick telemetry: a preallocated ring the tick writes and non-real-time readers copy out.

The tick must not allocate, lock or call the network, so it writes one row of float64 per tick
into a flat ``array('d')`` (item assignment, no new objects beyond the floats it already has) and
then advances ``written``. Readers (the Zenoh publisher, a recorder, ``--record``) keep their own
cursor and call ``read(cursor)``, which returns the rows written since as a numpy array copy and
tells them how many rows were overwritten before they got to them (``lost``). Under the GIL the
writer's row is complete before ``written`` moves, so a reader never sees half a row.

The row's layout is the pin table of ``daemon/telemetry_pins.py`` (``HEAD_FIELDS``, ``AXIS_FIELDS``,
and the offsets by name ``HEAD_PIN``, ``AXIS_PIN``, ``axis_column``), re-exported here; every writer
and reader takes its offsets from it, never from a hand-counted index.

``anchor`` (a ``daemon.timing.anchor.TimeAnchor``, None until the loop starts) is set once by the
loop before its first row: every reader can turn ``t_s`` into UTC with it (``utc_ns_at``).
"""

from __future__ import annotations

from array import array
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from daemon.telemetry_pins import AXIS_FIELDS, AXIS_PIN, HEAD_FIELDS, HEAD_PIN, axis_column, columns, row_width

if TYPE_CHECKING:
    from daemon.timing.anchor import TimeAnchor

__all__ = ["AXIS_FIELDS", "AXIS_PIN", "HEAD_FIELDS", "HEAD_PIN", "TelemetryRing", "axis_column", "columns", "read_rows",
           "row_width"]


class TelemetryRing:
    """Single writer (the tick), any number of readers, each with its own cursor."""

    __slots__ = ("axes", "columns", "row_len", "capacity", "written", "anchor", "_buf", "_readers")

    def __init__(self, axes: Sequence[str], capacity_rows: int = 8192) -> None:
        if capacity_rows < 2:
            raise ValueError("capacity_rows must be >= 2")
        self.axes = tuple(axes)
        self.columns = columns(self.axes)
        self.row_len = len(self.columns)
        self.capacity = int(capacity_rows)
        self.written = 0  # rows written since start; row r lives at (r % capacity)
        self.anchor: TimeAnchor | None = None  # TimeAnchor of loop time 0, set by the loop once before its first row
        self._buf = array("d", bytes(8 * self.row_len * self.capacity))
        self._readers: dict[str, int] = {}  # lossless readers' cursors (lockstep back-pressure)

    def track(self, reader: str, cursor: int | None) -> None:
        """A reader that must lose nothing reports its cursor (None: stop tracking it). Only a
        lockstep loop honours it (``backpressure``): real time cannot wait for anyone."""
        if cursor is None:
            self._readers.pop(reader, None)
        else:
            self._readers[reader] = cursor

    def backpressure(self) -> bool:
        """True when a tracked reader is more than 3/4 of the ring behind."""
        readers = self._readers
        return bool(readers) and self.written - min(readers.values()) > (3 * self.capacity) // 4

    def row_offset(self) -> int:
        """Where the tick writes its next row (flat index); then it calls ``commit()``."""
        return (self.written % self.capacity) * self.row_len

    @property
    def buffer(self) -> array:
        return self._buf

    def commit(self) -> None:
        self.written += 1

    def read(self, cursor: int, max_rows: int | None = None) -> tuple[np.ndarray, int, int]:
        """Rows since ``cursor`` -> (rows [n, row_len] copy, new cursor, rows lost before cursor).
        Off the tick: it allocates. (``read_rows``: the same for the shared-memory ring.)"""
        return read_rows(self, cursor, max_rows)


def read_rows(ring, cursor: int, max_rows: int | None = None) -> tuple[np.ndarray, int, int]:
    """Rows of ``ring`` (``TelemetryRing`` or ``SharedTelemetryRing``: ``written``, ``capacity``,
    ``row_len`` and the float64 buffer ``_buf`` the tick writes) since ``cursor`` -> (a copy, the new
    cursor, rows lost). Rows already overwritten are skipped and counted in ``lost``: the reader fell
    more than ``capacity`` rows behind. ``written`` is read again after the copy, so rows the writer
    lapped meanwhile are dropped and counted, never returned torn."""
    end = ring.written
    lost = 0
    oldest = end - ring.capacity + 1  # one row of slack: the tick may be writing row `end`
    if cursor < oldest:
        lost = oldest - cursor
        cursor = oldest
    if max_rows is not None:
        end = min(end, cursor + max_rows)
    n = end - cursor
    if n <= 0:
        return np.empty((0, ring.row_len)), cursor, lost
    flat = np.frombuffer(ring._buf, dtype=np.float64).reshape(ring.capacity, ring.row_len)
    i0, i1 = cursor % ring.capacity, end % ring.capacity
    rows = flat[i0:i1].copy() if i0 < i1 else np.concatenate((flat[i0:], flat[:i1]))
    overrun = ring.written - ring.capacity + 1 - cursor
    if overrun > 0:
        overrun = min(overrun, n)  # never count more lost than were taken
        rows = rows[overrun:]
        lost += overrun
    return rows, end, lost
