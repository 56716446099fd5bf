"""Telemetry out: read the ``TelemetryRing`` every few ms off the tick, publish per-axis binary
batches (``telemetry_codec``) and a decimated JSON stream for HMIs.

The tick only writes the ring; this runs in its own thread (a ``PeriodicWorker``). Each run takes
every row committed since the last one (up to ``MAX_ROWS`` a batch, looping while more wait) and
publishes one batch per axis with that axis's ``seq``. Binary batches use congestion control
BLOCK: completeness matters more than this thread's timeliness, and if a subscriber's link stalls
it is this thread that waits, never the tick; the ring (several seconds deep) absorbs the wait and
any overrun is counted in the next batch's ``lost_rows``. The JSON stream is the newest row at
``telemetry_json_rate_hz``, congestion control DROP: an HMI wants now, not everything.

In a lockstep run the publisher reports its cursor to the ring (``TelemetryRing.track``, when the
runtime has it) so the loop can wait for it instead of overrunning it.
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence

import zenoh

from daemon.net.keys import KeySpace
from daemon.net.messages import dumps, telemetry_json
from daemon.net.telemetry_codec import MAX_ROWS, encode_batch
from daemon.runtime.telemetry import AXIS_FIELDS, TelemetryRing

TRACK_NAME = "zenoh-telemetry"


class TelemetryPublisher:
    def __init__(self, session: zenoh.Session, keys: KeySpace, ring: TelemetryRing, axes: Sequence[str],
                 json_rate_hz: float) -> None:
        if tuple(ring.axes) != tuple(axes):
            raise ValueError(f"telemetry ring axes {ring.axes} differ from the daemon's {tuple(axes)}")
        self.ring = ring
        self.axes = tuple(axes)
        self.stream_id = int.from_bytes(os.urandom(4), "little")
        self.seq = [0] * len(self.axes)
        self.rows_published = 0
        self.lost_rows = 0
        self.batches = 0
        self.json_messages = 0
        self._json_period_s = 1.0 / json_rate_hz
        self._next_json = 0.0
        self._cursor = ring.written
        self._nf = len(AXIS_FIELDS)
        self._track = getattr(ring, "track", None)
        self._pubs = [session.declare_publisher(keys.telemetry_bin(a), encoding=zenoh.Encoding.APPLICATION_OCTET_STREAM,
                                                congestion_control=zenoh.CongestionControl.BLOCK,
                                                priority=zenoh.Priority.DATA)
                      for a in self.axes]
        self._json_pub = session.declare_publisher(keys.telemetry_json, encoding=zenoh.Encoding.APPLICATION_JSON,
                                                   congestion_control=zenoh.CongestionControl.DROP,
                                                   priority=zenoh.Priority.DATA_LOW)
        if self._track is not None:
            self._track(TRACK_NAME, self._cursor)

    def run_once(self) -> None:
        """Publish what the ring holds since the last call (the ``PeriodicWorker``'s body)."""
        while True:
            rows, cursor, lost = self.ring.read(self._cursor, max_rows=MAX_ROWS)
            self._cursor = cursor
            n = rows.shape[0]
            self.lost_rows += lost
            if n == 0:
                break
            first_row = cursor - n
            ticks, t_s = rows[:, 0], rows[:, 1]
            count = len(self.axes)
            nf = self._nf
            anchor = self.ring.anchor
            utc_ns, mono_ns = (0, 0) if anchor is None else (anchor.utc_ns, anchor.mono_ns)
            for i, pub in enumerate(self._pubs):
                values = rows[:, 2 + i * nf: 2 + (i + 1) * nf]
                pub.put(encode_batch(i, count, self.stream_id, self.seq[i], first_row, ticks, t_s, values, lost,
                                     utc_ns, mono_ns))
                self.seq[i] = (self.seq[i] + 1) & 0xFFFFFFFF
            self.batches += 1
            self.rows_published += n
            lost = 0
            now = time.monotonic()
            if now >= self._next_json:
                self._json_pub.put(dumps(telemetry_json(rows[-1].tolist(), self.axes, anchor)))
                self.json_messages += 1
                self._next_json = max(self._next_json + self._json_period_s, now)
            if self._track is not None:
                self._track(TRACK_NAME, self._cursor)
            if n < MAX_ROWS:
                break

    def close(self) -> None:
        if self._track is not None:
            self._track(TRACK_NAME, None)
        for p in (*self._pubs, self._json_pub):
            try:
                p.undeclare()
            except Exception:  # noqa: BLE001, S110 - already undeclared with a closed session
                pass

    def stats(self) -> dict:
        return {"stream_id": self.stream_id, "batches": self.batches, "rows": self.rows_published,
                "lost_rows": self.lost_rows, "json_messages": self.json_messages}
