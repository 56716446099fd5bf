"""MCAP out (the ``mcap`` package): the channels of ``channels`` with their JSON schemas, so a
recording opens in Foxglove and PlotJuggler with the live view's layout.

``McapSink`` is the file; ``McapRecorder`` fills one from the telemetry ring inside the daemon
(``hydrotrack run --record F.mcap``), off the tick, like ``runtime.recorder.CsvRecorder``.
Chunks are LZ4-compressed (the ``mcap`` package's own dependency; ZSTD would need one more).
Message log_time = the row's loop time in UTC by the loop's anchor; without one (an experiment's
simulated time) loop time from the epoch, and the file's metadata says which.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from daemon.recording import channels as C
from daemon.runtime.recorder import RingRecorder

if TYPE_CHECKING:
    from daemon.timing.anchor import TimeAnchor

PERIOD_S = 0.05


def _mcap():
    try:
        from mcap.writer import CompressionType, Writer
    except ImportError as exc:  # the [viz] extra
        raise RuntimeError("MCAP recording needs the 'mcap' package: pip install 'hydrotrack[viz]' "
                           "(or record --format csv)") from exc
    return Writer, CompressionType


def require_mcap(what: str) -> str | None:
    """None when the ``mcap`` package is importable, else the message for the user (no traceback)."""
    try:
        _mcap()
    except RuntimeError as exc:
        return f"{what}: {exc}"
    return None


class McapSink:
    """An MCAP file with the hydrotrack channels registered (axes, events, status, faults)."""

    def __init__(self, path: Path | str, axes: Sequence[str], *, profile: str = "hydrotrack") -> None:
        Writer, CompressionType = _mcap()
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = self.path.open("wb")
        self.w = Writer(self._f, compression=CompressionType.LZ4)
        self.w.start(profile=profile, library="hydrotrack")
        self.axes = tuple(axes)
        self.messages = C.AxisMessages()
        sid = self.w.register_schema(name=C.AXIS_SAMPLE_SCHEMA["title"], encoding="jsonschema",
                                     data=json.dumps(C.AXIS_SAMPLE_SCHEMA).encode())
        self.axis_channel = {a: self.w.register_channel(topic=C.axis_topic(a), message_encoding="json", schema_id=sid)
                             for a in self.axes}
        self.topic_channel: dict[str, int] = {}
        for topic in (C.EVENTS_TOPIC, C.STATUS_TOPIC, C.FAULTS_TOPIC):
            schema = C.SCHEMAS[topic]
            s = self.w.register_schema(name=schema["title"], encoding="jsonschema", data=json.dumps(schema).encode())
            self.topic_channel[topic] = self.w.register_channel(topic=topic, message_encoding="json", schema_id=s)
        self._seq: dict[int, int] = {}
        self.counts: dict[str, int] = {C.axis_topic(a): 0 for a in self.axes}
        self.anchor: TimeAnchor | None = None
        self.closed = False

    def log_time_ns(self, t_s: float) -> int:
        a = self.anchor
        return a.utc_ns_at(t_s) if a is not None else round(t_s * 1e9)

    def add_message(self, channel: int, t_ns: int, data: bytes) -> None:
        """One message on ``channel`` (an id from ``axis_channel`` or ``topic_channel``), its own sequence."""
        seq = self._seq.get(channel, 0)
        self._seq[channel] = seq + 1
        self.w.add_message(channel_id=channel, log_time=t_ns, data=data, publish_time=t_ns, sequence=seq)

    def write_axis_rows(self, axis: str, ticks: np.ndarray, t_s: np.ndarray, values: np.ndarray,
                        first_row: int) -> None:
        """``values`` [n, len(AXIS_FIELDS)] in ring order (``AXIS_PIN``), ring rows ``first_row``.."""
        ch = self.axis_channel[axis]
        msgs = self.messages.encode_block(ticks, t_s, values, first_row)
        base = self.anchor.utc_ns if self.anchor is not None else 0
        for t, m in zip(t_s.tolist(), msgs, strict=True):
            self.add_message(ch, base + round(t * 1e9), m)
        self.counts[C.axis_topic(axis)] += len(msgs)

    def write_ring_rows(self, rows: np.ndarray, first_row: int) -> None:
        """Rows of the telemetry ring (``tick``, ``t_s``, then each axis's fields), from ring row ``first_row``."""
        nf = len(C.AXIS_FIELDS)
        ticks, t_s = rows[:, 0].astype(np.int64), rows[:, 1]
        for i, a in enumerate(self.axes):
            self.write_axis_rows(a, ticks, t_s, rows[:, 2 + i * nf: 2 + (i + 1) * nf], first_row)

    def write_json(self, topic: str, t_s: float, obj: dict, t_ns: int | None = None) -> None:
        from daemon.net.messages import dumps

        self.add_message(self.topic_channel[topic], self.log_time_ns(t_s) if t_ns is None else t_ns, dumps(obj))
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def close(self, metadata: dict | None = None) -> None:
        if self.closed:
            return
        self.closed = True
        meta = {"axes": ",".join(self.axes), "schema_version": "1",
                "time_base": "none" if self.anchor is None else ("simulated" if self.anchor.simulated else "utc")}
        if self.anchor is not None:
            meta.update({k: str(v) for k, v in self.anchor.as_json().items()})
        meta.update({k: str(v) for k, v in (metadata or {}).items()})
        self.w.add_metadata("hydrotrack", meta)
        self.w.finish()
        self._f.close()


class McapRecorder(RingRecorder):
    """``hydrotrack run --record F.mcap``: the ring to MCAP off the tick (same contract as CsvRecorder:
    lossless in lockstep through the ring's reader tracking, counted losses in real time)."""

    STATUS_PERIOD_S = 0.5

    def __init__(self, ring, path: Path | str, lossless: bool, log, status=None) -> None:
        super().__init__(ring, "recorder-mcap", path, lossless, log)  # the ring read as CsvRecorder reads it
        self.status = status  # the daemon's status(): /status every STATUS_PERIOD_S, /faults on change
        self._status_due = 0.0
        self._faults = C.FaultsOnChange()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.sink: McapSink | None = None
        self._lock = threading.Lock()  # the writer thread and the event listener share the file
        self._event_seq = 0

    def start(self) -> None:
        self.sink = McapSink(self.path, self.ring.axes)
        self.reader.attach()
        self._thread = threading.Thread(target=self._run, name="hydrotrack-recorder-mcap", daemon=True)
        self._thread.start()

    def _flush(self) -> None:
        with self._lock:
            self._flush_locked()

    def _flush_locked(self) -> None:
        sink = self.sink
        if sink is None:
            raise RuntimeError("McapRecorder flushed before start()")
        rows, first_row, _ = self.reader.read(max_rows=4096)
        if len(rows):
            if sink.anchor is None:
                sink.anchor = self.ring.anchor
            sink.write_ring_rows(rows, first_row)

    def _run(self) -> None:
        import time

        while not self._stop.wait(PERIOD_S):
            while True:
                before = self.rows
                self._flush()
                if self.rows - before < 4096:
                    break
            now = time.monotonic()
            if self.status is not None and now >= self._status_due:
                self._status_due = now + self.STATUS_PERIOD_S
                self._write_status()

    def _write_status(self) -> None:
        try:
            st = dict(self.status())
        except Exception:  # noqa: BLE001 - a status that fails is not worth losing the recording
            return
        t = float(st.get("t_s") or 0.0)
        with self._lock:
            if self.sink is None or self.sink.closed:
                return
            if self.sink.anchor is None:
                if self.ring.anchor is None:
                    return  # the loop has not started: no time to file it under yet
                self.sink.anchor = self.ring.anchor
            self.sink.write_json(C.STATUS_TOPIC, t, st)
            faults = self._faults.message(t, st.get("faults") or [])
            if faults is not None:
                self.sink.write_json(C.FAULTS_TOPIC, t, faults)

    def on_event(self, ev) -> None:
        """An ``api.Event`` listener: events into the same file (called on the supervisor's thread)."""
        from daemon.net.messages import event_json

        with self._lock:
            if self.sink is not None and not self.sink.closed:
                if self.sink.anchor is None:
                    self.sink.anchor = self.ring.anchor
                self._event_seq += 1
                self.sink.write_json(C.EVENTS_TOPIC, ev.t_s,
                                     event_json(ev, self._event_seq, "runtime", self.ring.anchor))

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        if self.sink is not None:
            if self.status is not None:
                self._write_status()
            with self._lock:
                for _ in range(1 + self.ring.capacity // 4096):  # the loop has stopped: what is left
                    self._flush_locked()
                self.sink.close({"rows": self.rows, "lost_rows": self.lost, "source": "hydrotrack run --record"})
        self.reader.detach()
        self.log.info("recording written", path=str(self.path), rows=self.rows, lost=self.lost)


def write_batches_mcap(path: Path, axes: Sequence[str], batches: dict[str, list], events: Sequence[dict] = (),
                       statuses: Sequence[dict] = ()) -> int:
    """``hydrotrack record``: Zenoh telemetry batches (``telemetry_codec``), events and status as MCAP.
    Each axis's rows go in tick order, duplicates dropped; returns the number of distinct ticks."""
    from daemon.net.telemetry_codec import FIELDS
    from daemon.timing.anchor import TimeAnchor

    sink = McapSink(path, axes)
    first = next((b for a in axes for b in batches.get(a, [])), None)
    if first is not None and first.loop_start_utc_ns:
        sink.anchor = TimeAnchor(first.loop_start_utc_ns, first.loop_start_mono_ns, first.loop_start_mono_ns == 0, 0)
    skip = len(FIELDS) - len(C.AXIS_FIELDS)
    all_ticks: set[int] = set()
    for a in axes:
        bs = sorted(batches.get(a, []), key=lambda b: b.first_tick)
        last = -1
        for b in bs:
            ticks, t_s = b.ticks, b.t_s
            keep = ticks > last
            if not keep.any():
                continue
            first = int(np.argmax(keep))  # duplicates are a prefix (batches sorted by first tick)
            vals = b.rows[first:, skip:].astype(np.float64)
            sink.write_axis_rows(a, ticks[first:], t_s[first:], vals, b.first_row + first)
            all_ticks.update(ticks[keep].tolist())
            last = int(ticks[keep][-1])
    on_change = C.FaultsOnChange()
    for st in statuses:
        t = float(st.get("t_s") or 0.0)
        sink.write_json(C.STATUS_TOPIC, t, st)
        faults = on_change.message(t, st.get("faults") or [])
        if faults is not None:
            sink.write_json(C.FAULTS_TOPIC, t, faults)
    for ev in sorted(events, key=lambda e: e.get("t_s") or 0.0):
        sink.write_json(C.EVENTS_TOPIC, float(ev.get("t_s") or 0.0), ev)
    sink.close({"source": "hydrotrack record", "ticks": len(all_ticks)})
    return len(all_ticks)
