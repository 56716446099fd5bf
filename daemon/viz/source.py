"""The viz's Zenoh side: decode the daemon's streams and hand them to the sinks.

Zenoh calls the callbacks on its own threads; each sink's ``on_*`` must be quick and thread-safe
(the Foxglove SDK's ``Channel.log`` is; the web hub takes a lock). The viz is a client like any
other: the daemon does not know it is there, and it can be started and stopped at any time.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from typing import Protocol

from daemon.net.telemetry_codec import GapTracker, TelemetryBatch, TelemetryDecodeError, decode_batch


class Sink(Protocol):
    def on_batch(self, axis: str, batch: TelemetryBatch) -> None: ...
    def on_event(self, ev: dict) -> None: ...
    def on_status(self, st: dict) -> None: ...


class ZenohSource:
    def __init__(self, client, sinks: Sequence[Sink]) -> None:
        self.client = client
        self.axes = tuple(client.axes)
        self.sinks = list(sinks)
        self.trackers = {a: GapTracker() for a in self.axes}
        self.decode_errors = 0
        self._lock = threading.Lock()
        self._subs: list = []

    def start(self) -> ZenohSource:
        c = self.client
        self._subs = [c.subscribe_telemetry_bin(self._on_bin), c.subscribe_events(self._on_event),
                      c.subscribe_json(c.keys.status, self._on_status)]
        return self

    def _on_bin(self, axis: str, data: bytes) -> None:
        try:
            b = decode_batch(data)
        except TelemetryDecodeError:
            self.decode_errors += 1
            return
        if axis not in self.trackers:
            return
        with self._lock:  # one axis's batches in order through every sink
            self.trackers[axis].add(b)
            for s in self.sinks:
                s.on_batch(axis, b)

    def _on_event(self, ev: dict) -> None:
        for s in self.sinks:
            s.on_event(ev)

    def _on_status(self, st: dict) -> None:
        for s in self.sinks:
            s.on_status(st)

    def stats(self) -> dict:
        return {"decode_errors": self.decode_errors, **{a: t.as_dict() for a, t in self.trackers.items()}}

    def close(self) -> None:
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:  # noqa: BLE001, S110 - session already closed
                pass
        self._subs = []
