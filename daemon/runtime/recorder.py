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
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import TextIO

import numpy as np

from daemon.runtime.telemetry import HEAD_PIN, TelemetryRing

PERIOD_S = 0.02
#: Appended to the ring's columns in every row (see the module docstring).
MARK_COLUMNS = ("skipped_ticks", "lost_rows")
_TICK = HEAD_PIN["tick"]  # the ring's pin table, not a counted index


class CsvRecorder:
    def __init__(self, ring: TelemetryRing, path: Path | str, lossless: bool, log) -> None:
        self.ring = ring
        self.path = Path(path)
        self.lossless = lossless
        self.log = log
        self.rows = 0
        self.lost = 0
        self.skipped_ticks = 0
        self._cursor = ring.written
        # The tick index of the row before the first we will write (ticks start at 1); None when the
        # loop had already run and that row is no longer in the ring: the first row is then unmarked.
        self._prev_tick: int | None = 0 if self._cursor == 0 else self._tick_before(self._cursor)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._f: TextIO | None = None
        # Integers as integers (tick, state); signals with 9 significant digits (float64 -> text
        # round-trips to 1e-9 relative, enough for 25 um counts on a 0.3 m stroke).
        self.columns = (*ring.columns, *MARK_COLUMNS)
        self._fmt = ["%d" if c == "tick" or c.endswith(".state") else "%.9g" for c in ring.columns] + ["%d", "%d"]

    def _tick_before(self, cursor: int) -> int | None:
        rows, _, lost = self.ring.read(cursor - 1, max_rows=1)
        return int(rows[0, _TICK]) if len(rows) and not lost else None

    def start(self, background: bool = True) -> None:
        """Open the file and write the header; ``background``: a thread calls ``flush()`` every
        ``PERIOD_S`` (False: the caller does, e.g. a test on a hand-driven loop)."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = self.path.open("w")
        self._f.write(",".join(self.columns) + "\n")
        if self.lossless:
            self.ring.track("recorder", self._cursor)
        if background:
            self._thread = threading.Thread(target=self._run, name="hydrotrack-recorder", daemon=True)
            self._thread.start()

    def flush(self) -> None:
        """Append the rows written since the last flush, each marked (see the module docstring)."""
        f = self._f
        if f is None:
            raise RuntimeError("CsvRecorder.flush() before start()")
        rows, self._cursor, lost = self.ring.read(self._cursor)
        if self.lossless:
            self.ring.track("recorder", self._cursor)
        if lost:
            self.lost += lost
            self.log.warning("recorder lost rows", lost=lost)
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
        np.savetxt(f, np.column_stack((rows, skipped, lost_col)), fmt=self._fmt, delimiter=",")
        self.rows += len(rows)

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
        self.ring.track("recorder", None)
        self.log.info("recording written", path=str(self.path), rows=self.rows, lost=self.lost,
                      skipped_ticks=self.skipped_ticks)
