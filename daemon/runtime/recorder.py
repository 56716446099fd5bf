"""``hydrotrack run --record FILE.csv``: every tick's telemetry row to a CSV file, off the tick.

A thread copies new rows from the telemetry ring every ``PERIOD_S`` and appends them. In real time
a recorder that falls more than the ring behind loses rows (counted and logged, never blocking
the loop); in lockstep it registers its cursor so the loop waits for it and nothing is lost.

A gap in the ``tick`` column has two causes that a reader must tell apart, so every row says which:

* ``skipped_ticks``: deadlines the loop's clock skipped right before this row (a tick overran, the
  clock jumped to the next deadline ahead: ``daemon/timing/clock.py``). Those ticks never ran: no
  sample was read, no command was sent. ``tick - previous tick - 1 - lost_rows``.
* ``lost_rows``: rows that were recorded by the loop but overwritten in the ring before this
  recorder copied them (real time only). Those ticks ran; only their record is missing.

Computed here, off the tick, from the tick index (the loop writes nothing extra); exact, because
the ring says how many rows it lost and where (right before the first row it returns).

Two pieces here serve every recorder and every CSV of the project:

* ``RingCursor``: a recorder's reading of the ring (its cursor, lockstep's lossless tracking, the
  rows lost in real time, counted and logged); ``CsvRecorder`` and the MCAP recorder
  (``daemon/recording/mcap_out.py``) both read through one.
* ``CsvWriter``: the one CSV format (``run --record``, ``hydrotrack record``, every experiment's
  CSV): a header of column names, integers as integers (``tick``, ``state``, the marks), ``t_s`` to
  the nanosecond, every other value with 9 significant digits (float64 -> text round-trips to 1e-9
  relative, enough for 25 um counts on a 0.3 m stroke), NaN as ``nan`` (an integer column's as an
  empty cell).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import TextIO

import numpy as np

from daemon.runtime.telemetry import HEAD_PIN, TelemetryRing

PERIOD_S = 0.02
#: Appended to the ring's columns in every row (see the module docstring).
MARK_COLUMNS = ("skipped_ticks", "lost_rows")
_TICK = HEAD_PIN["tick"]  # the ring's pin table, not a counted index
#: Columns that hold integers: written as integers.
_INT_COLUMNS = frozenset({"tick", "row", *MARK_COLUMNS})


class CsvWriter:
    """The project's one CSV format (see the module docstring): the header on construction, then
    ``write(rows)`` blocks of float rows [n, len(columns)]."""

    def __init__(self, f: TextIO, columns: Sequence[str]) -> None:
        self.f = f
        self.columns = tuple(columns)
        self._int = [c in _INT_COLUMNS or c.endswith(".state") for c in self.columns]
        self._fmt = ["%d" if i else ("%.9f" if c == "t_s" else "%.9g") for c, i in zip(self.columns, self._int,
                                                                                         strict=True)]
        f.write(",".join(self.columns) + "\n")

    def write(self, rows: np.ndarray) -> None:
        rows = np.asarray(rows, dtype=float)
        if rows.ndim != 2 or rows.shape[1] != len(self.columns):
            raise ValueError(f"rows of {rows.shape[1:] or 'no'} values for {len(self.columns)} columns")
        if not rows.size:
            return
        ints = rows[:, self._int]
        if np.isfinite(ints).all():
            np.savetxt(self.f, rows, fmt=self._fmt, delimiter=",")
            return
        # an integer column without a value (an axis missing at a tick): an empty cell
        for r in rows.tolist():
            self.f.write(",".join("" if i and not math.isfinite(v) else fmt % v
                                  for v, fmt, i in zip(r, self._fmt, self._int, strict=True)) + "\n")


class RingCursor:
    """A recorder's reading of the telemetry ring: its own cursor; in lockstep (``lossless``) the
    ring knows it, so the loop waits for it; in real time rows it fell behind on are lost, counted
    and logged."""

    def __init__(self, ring: TelemetryRing, name: str, lossless: bool, log) -> None:
        self.ring, self.name, self.lossless, self.log = ring, name, lossless, log
        self.cursor = ring.written
        self.rows = 0
        self.lost = 0

    def attach(self) -> None:
        if self.lossless:
            self.ring.track(self.name, self.cursor)

    def read(self, max_rows: int | None = None) -> tuple[np.ndarray, int, int]:
        """The rows since the last read -> (rows, ring row number of the first, rows lost before it)."""
        rows, self.cursor, lost = self.ring.read(self.cursor, max_rows)
        if self.lossless:
            self.ring.track(self.name, self.cursor)
        if lost:
            self.lost += lost
            self.log.warning("recorder lost rows", lost=lost)
        self.rows += len(rows)
        return rows, self.cursor - len(rows), lost

    def detach(self) -> None:
        self.ring.track(self.name, None)


class RingRecorder:
    """What every recorder of the ring has: its ``RingCursor`` and the counts it keeps."""

    def __init__(self, ring: TelemetryRing, name: str, path: Path | str, lossless: bool, log) -> None:
        self.ring = ring
        self.path = Path(path)
        self.lossless = lossless
        self.log = log
        self.reader = RingCursor(ring, name, lossless, log)

    @property
    def rows(self) -> int:
        return self.reader.rows

    @property
    def lost(self) -> int:
        return self.reader.lost


class CsvRecorder(RingRecorder):
    def __init__(self, ring: TelemetryRing, path: Path | str, lossless: bool, log) -> None:
        super().__init__(ring, "recorder", path, lossless, log)
        self.skipped_ticks = 0
        # The tick index of the row before the first we will write (ticks start at 1); None when the
        # loop had already run and that row is no longer in the ring: the first row is then unmarked.
        cursor = self.reader.cursor
        self._prev_tick: int | None = 0 if cursor == 0 else self._tick_before(cursor)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._f: TextIO | None = None
        self._csv: CsvWriter | None = None
        self.columns = (*ring.columns, *MARK_COLUMNS)

    def _tick_before(self, cursor: int) -> int | None:
        rows, _, lost = self.ring.read(cursor - 1, max_rows=1)
        return int(rows[0, _TICK]) if len(rows) and not lost else None

    def start(self, background: bool = True) -> None:
        """Open the file and write the header; ``background``: a thread calls ``flush()`` every
        ``PERIOD_S`` (False: the caller does, e.g. a test on a hand-driven loop)."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = self.path.open("w")
        self._csv = CsvWriter(self._f, self.columns)
        self.reader.attach()
        if background:
            self._thread = threading.Thread(target=self._run, name="hydrotrack-recorder", daemon=True)
            self._thread.start()

    def flush(self) -> None:
        """Append the rows written since the last flush, each marked (see the module docstring)."""
        out = self._csv
        if out is None:
            raise RuntimeError("CsvRecorder.flush() before start()")
        rows, _, lost = self.reader.read()
        if not len(rows):
            return
        ticks = rows[:, _TICK].astype(np.int64)
        prev = np.empty_like(ticks)
        prev[1:] = ticks[:-1]
        prev[0] = ticks[0] - 1 - lost if self._prev_tick is None else self._prev_tick
        skipped = ticks - prev - 1
        skipped[0] -= lost
        lost_col = np.zeros_like(ticks)
        lost_col[0] = lost
        self._prev_tick = int(ticks[-1])
        self.skipped_ticks += int(skipped.sum())
        out.write(np.column_stack((rows, skipped, lost_col)))

    def _run(self) -> None:
        while not self._stop.wait(PERIOD_S):
            self.flush()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        if self._f is not None:
            self.flush()
            self._f.close()
            self._f = None
        self.reader.detach()
        self.log.info("recording written", path=str(self.path), rows=self.rows, lost=self.lost,
                      skipped_ticks=self.skipped_ticks)
