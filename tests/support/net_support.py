"""Shared pieces of the network tests: a fake ``RuntimeHandle``, a 1 kHz ring writer, free ports,
configs on loopback, client sessions. Not a test module (no ``test_`` prefix)."""

from __future__ import annotations

import contextlib
import json
import socket
import threading
import time
from collections.abc import Callable

import zenoh

from daemon.config import parse_config
from daemon.net.session import client_config
from daemon.runtime.api import Event, TargetRequest, TargetResult
from daemon.runtime.telemetry import AXIS_FIELDS, AXIS_PIN, TelemetryRing

NF = len(AXIS_FIELDS)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def make_cfg(port: int | None = None, *, zenoh_cfg: dict | None = None, targets: dict | None = None):
    z = {"listen": [f"tcp/127.0.0.1:{port or free_port()}"], "multicast_scouting": False}
    z.update(zenoh_cfg or {})
    return parse_config({"machine": "testline", "zenoh": z, "targets": targets or {}})


def wait_until(pred: Callable[[], bool], timeout_s: float = 5.0, poll_s: float = 0.005) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(poll_s)
    return pred()


@contextlib.contextmanager
def client(cfg, **kw):
    s = zenoh.open(client_config(cfg.zenoh, **kw))
    try:
        yield s
    finally:
        s.close()


def get_json(session, key: str, payload: bytes | str | None = None, timeout_s: float = 3.0) -> list[dict]:
    out = []
    for r in session.get(key, payload=payload, timeout=timeout_s):
        if r.ok is not None:
            out.append(json.loads(r.ok.payload.to_bytes()))
        else:
            out.append({"zenoh_error": r.err.payload.to_string()})
    return out


class FakeHandle:
    """Records every call; answers targets like the runtime does (and emits its events)."""

    def __init__(self, machine: str = "testline", axes=("x", "y"), ring_rows: int = 16384) -> None:
        self.machine = machine
        self.axes = tuple(axes)
        self.telemetry = TelemetryRing(self.axes, ring_rows)
        self.submitted: list[tuple[int, TargetRequest]] = []  # (monotonic_ns at the call, request)
        self.commands: list[tuple[str, dict | None]] = []
        self.listeners: list[Callable[[Event], None]] = []
        self.result = TargetResult(True, planned_duration_s=0.25)
        self.submit_delay_s = 0.0
        self.after_submit: Callable[[TargetRequest], None] | None = None
        self._lock = threading.Lock()

    # -- RuntimeHandle ----------------------------------------------------------------------------
    def submit_target(self, request: TargetRequest) -> TargetResult:
        t = time.monotonic_ns()
        with self._lock:
            self.submitted.append((t, request))
        if self.submit_delay_s:
            time.sleep(self.submit_delay_s)
        r = self.result
        if r.accepted:
            self.emit("accepted", request.target_id, planned_duration_s=r.planned_duration_s)
        else:
            self.emit("rejected", request.target_id, reason=r.reason)
        if self.after_submit is not None:
            self.after_submit(request)
        return r

    def command(self, name, args=None):
        with self._lock:
            self.commands.append((name, None if args is None else dict(args)))
        if name == "gains":
            return {"ok": True, "gains": {a: {"k1_mA_per_m": 2.0e4} for a in self.axes}}
        return {"ok": True, "command": name, "args": args}

    def status(self):
        return {"machine": self.machine, "state": "ENABLED", "axes": {a: {"state": "ENABLED"} for a in self.axes},
                "faults": [], "loop": {"wake_p99_s": 1e-4}}

    def add_event_listener(self, cb) -> None:
        self.listeners.append(cb)

    # -- test side --------------------------------------------------------------------------------
    def emit(self, kind: str, target_id=None, axis=None, **data) -> None:
        ev = Event(kind, time.monotonic(), target_id, axis, data)
        for cb in list(self.listeners):
            cb(ev)

    def requests(self) -> list[TargetRequest]:
        with self._lock:
            return [r for _, r in self.submitted]


def row_value(k: int, axis_index: int, field_index: int) -> float:
    """A distinct, checkable value for row k (fits float32 well enough to compare at 1e-6)."""
    return (axis_index + 1) * 0.1 + field_index * 0.01 + (k % 1000) * 1e-5


class RingWriter(threading.Thread):
    """Writes rows into a TelemetryRing like the tick: at ``rate_hz`` (real time) for ``seconds``."""

    def __init__(self, ring: TelemetryRing, seconds: float, rate_hz: float = 1000.0, period_s: float = 0.001) -> None:
        super().__init__(daemon=True, name="ring-writer")
        self.ring, self.seconds, self.rate_hz, self.period_s = ring, seconds, rate_hz, period_s
        self.rows = 0
        self.stop_event = threading.Event()

    def write_row(self, k: int) -> None:
        ring = self.ring
        buf, off = ring.buffer, ring.row_offset()
        buf[off] = float(k)
        buf[off + 1] = k * self.period_s
        for i in range(len(ring.axes)):
            base = off + 2 + i * NF
            for j in range(NF):
                buf[base + j] = row_value(k, i, j)
            buf[base + AXIS_PIN["state"]] = 2.0  # state ENABLED
        ring.commit()

    def run(self) -> None:
        t0 = time.monotonic()
        n_total = int(self.seconds * self.rate_hz)
        k = 0
        while k < n_total and not self.stop_event.is_set():
            due = int((time.monotonic() - t0) * self.rate_hz) + 1
            while k < min(due, n_total):
                k += 1
                self.write_row(k)
                self.rows = k
            time.sleep(0.0005)


__all__ = ["FakeHandle", "RingWriter", "client", "free_port", "get_json", "make_cfg", "row_value",
           "wait_until"]
