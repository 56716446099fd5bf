"""``ShmHandle``: the ``RuntimeHandle`` the companion's network face talks to.

It looks to ``ZenohService`` and ``ControlServer`` exactly like the daemon (``submit_target``,
``command``, ``status``, the telemetry ring, event listeners): each call becomes one JSON request
in the shared-memory mailbox (``daemon/runtime/face.py``) and waits, on the caller's thread, for
its reply by id. The face's threads are the mailbox's producers, so one lock here makes them a
single producer (the lock is on this side only: the real-time process takes none).

One reader thread, ``companion-rx``, sleeps on the socketpair; on every wake-up it takes the
replies and the events (handing these to the listeners in order; ``lost`` counts any the ring
overwrote). End of file there means the daemon is gone: ``parent_gone`` is set and the companion
exits.
"""

from __future__ import annotations

import itertools
import json
import select
import socket
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from daemon.runtime.api import Event, TargetRequest, TargetResult
from daemon.runtime.face import encode, event_from_json, result_from_json, target_to_json
from daemon.runtime.shm import MessageQueue, MessageRing
from daemon.runtime.shm_telemetry import SharedTelemetryRing

CALL_TIMEOUT_S = 10.0  # a target may be planned up to four times, each waiting up to 1 s for the tick


class FaceCallError(RuntimeError):
    """The daemon did not answer (mailbox full, time-out, gone)."""


class ShmHandle:
    def __init__(self, machine: str, axes: Sequence[str], names: Mapping[str, str], sock: socket.socket,
                 telemetry_rows: int) -> None:
        self.machine = machine
        self.axes = tuple(axes)
        self.telemetry = SharedTelemetryRing(names["tel"], self.axes, telemetry_rows)
        self.requests = MessageQueue(names["req"])
        self.replies = MessageQueue(names["rep"])
        self.events = MessageRing(names["ev"])
        self._ev_cursor = self.events.written  # from now: a new companion does not replay old events
        self.sock = sock
        self.parent_gone = threading.Event()
        self._ids = itertools.count(1)
        self._lock = threading.Lock()
        self._pending: dict[int, list] = {}
        self._listeners: list[Callable[[Event], None]] = []
        self._clocks: list[Callable[[], int]] = []
        self._thread = threading.Thread(target=self._rx, name="companion-rx", daemon=True)
        self.events_lost = 0

    def start(self) -> ShmHandle:
        self._thread.start()
        return self

    # -- requests ------------------------------------------------------------------------------------
    def notify(self, op: str, **fields: Any) -> None:
        """A message that wants no reply (``ready``, ``failed``)."""
        with self._lock:
            self.requests.put(encode({"id": 0, "op": op, **fields}))
        self._wake()

    def call(self, op: str, timeout_s: float = CALL_TIMEOUT_S, **fields: Any) -> Any:
        if self.parent_gone.is_set():
            raise FaceCallError("the daemon is gone")
        done = threading.Event()
        slot: list = [done, None]
        with self._lock:
            rid = next(self._ids)
            self._pending[rid] = slot
            ok = self.requests.put(encode({"id": rid, "op": op, **fields}))
        if not ok:
            self._pending.pop(rid, None)
            raise FaceCallError(f"the daemon's mailbox is full ({self.requests.slots} requests waiting)")
        self._wake()
        if not done.wait(timeout_s):
            self._pending.pop(rid, None)
            raise FaceCallError(f"the daemon did not answer within {timeout_s:g} s")
        reply = slot[1]
        if reply is None or "error" in reply:
            raise FaceCallError(reply.get("error", "the daemon is gone") if reply else "the daemon is gone")
        return reply.get("result")

    def _wake(self) -> None:
        try:
            self.sock.send(b"\x01", socket.MSG_DONTWAIT)
        except OSError:
            pass

    # -- the RuntimeHandle ---------------------------------------------------------------------------
    def add_arrival_clock(self, now_ns: Callable[[], int]) -> None:
        self._clocks.append(now_ns)

    def remove_arrival_clock(self, now_ns: Callable[[], int]) -> None:
        if now_ns in self._clocks:
            self._clocks.remove(now_ns)

    def submit_target(self, request: TargetRequest) -> TargetResult:
        if request.arrival_ns is None and self._clocks:
            # Stamped here with the Zenoh session's clock, as the daemon would (Daemon.add_arrival_clock).
            stamps = [time.time_ns()]
            for clock in list(self._clocks):
                try:
                    stamps.append(clock())
                except Exception:  # noqa: BLE001 - a closing session's clock no longer counts
                    continue
            request = TargetRequest(request.target_id, request.positions_m, request.move_time_s,
                                    request.max_velocity_m_per_s, max(stamps))
        try:
            return result_from_json(self.call("target", target=target_to_json(request)))
        except FaceCallError as err:
            return TargetResult(False, f"the control process did not take the target: {err}")

    def command(self, name: str, args: Mapping[str, Any] | None = None) -> dict[str, Any]:
        try:
            reply = dict(self.call("command", name=name, args=dict(args) if args else None))
        except FaceCallError as err:
            return {"ok": False, "error": str(err)}
        return self._with_counters(reply) if name == "status" else reply

    def status(self) -> dict[str, Any]:
        return self._with_counters(dict(self.call("status")))

    def _with_counters(self, st: dict[str, Any]) -> dict[str, Any]:
        """This side's overrun counters beside the daemon's view of the face."""
        face = st.get("face")
        if isinstance(face, dict):
            face["companion"] = {"events_lost": self.events_lost, "requests_refused": self.requests.refused,
                                 "replies_refused": self.replies.refused}
        return st

    def add_event_listener(self, callback: Callable[[Event], None]) -> None:
        self._listeners.append(callback)

    def remove_event_listener(self, callback: Callable[[Event], None]) -> None:
        if callback in self._listeners:
            self._listeners.remove(callback)

    # -- the reader thread ---------------------------------------------------------------------------
    def _rx(self) -> None:
        sock = self.sock
        while not self.parent_gone.is_set():
            try:
                readable, _, _ = select.select([sock], [], [], 0.2)
                eof = bool(readable) and not sock.recv(4096)
            except OSError:
                eof = True
            self._take_replies()
            self._take_events()
            if eof:
                self.parent_gone.set()
        for slot in list(self._pending.values()):  # callers waiting on a dead daemon: answered now
            slot[0].set()

    def _take_replies(self) -> None:
        while True:
            raw = self.replies.get()
            if raw is None:
                return
            try:
                msg = json.loads(raw)
            except ValueError:
                continue
            slot = self._pending.pop(msg.get("id", 0), None)
            if slot is not None:
                slot[1] = msg
                slot[0].set()

    def _take_events(self) -> None:
        records, self._ev_cursor, lost = self.events.read(self._ev_cursor)
        self.events_lost += lost
        for raw in records:
            try:
                ev = event_from_json(json.loads(raw))
            except (ValueError, KeyError, TypeError):
                continue
            for cb in list(self._listeners):
                try:
                    cb(ev)
                except Exception:  # noqa: BLE001 - a listener's bug must not stop the reader
                    continue

    def close(self) -> None:
        """Stop the reader and unmap the segments (the daemon owns and unlinks them). Unmapped here,
        not at interpreter exit, where ``SharedMemory.__del__`` would find our views still alive."""
        self.parent_gone.set()
        if self._thread.is_alive():
            self._thread.join(1.0)
        if self._thread.is_alive():
            return  # still reading: the mappings go with the process
        for seg in (self.telemetry, self.requests, self.replies, self.events):
            seg.close()
