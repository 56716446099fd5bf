"""What the operator page shows, kept up to date from the Zenoh callbacks (any thread) and read by
the web server's frame task: the newest row per axis, the status, the active faults, the last
targets with their outcome, and a sequence number per push so the page can tell it advances.

Decimation: the page gets at most ``rate_hz`` frames a second, each with the rows of every axis
taken every ``1 / rate_hz`` of loop time since the last frame (a 50 Hz view of a 1 kHz stream:
what a plot a few hundred pixels wide can show).
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict, deque

import numpy as np

from daemon.net.telemetry_codec import FIELDS, TelemetryBatch
from daemon.recording import channels as C

_MAX_TARGETS = 12
_MAX_EVENTS = 50
_IX = {f: FIELDS.index(f) for f in C.AXIS_FIELDS}


class Hub:
    def __init__(self, axes, rate_hz: float = 50.0) -> None:
        self.axes = tuple(axes)
        self.period_s = 1.0 / rate_hz
        self._lock = threading.Lock()
        self._pending: dict[str, list] = {a: [] for a in self.axes}  # decimated rows since the last frame
        self._next_t: dict[str, float] = dict.fromkeys(self.axes, -1.0)
        self._stream: dict[str, int] = {}
        self.latest: dict[str, dict] = {}
        self.status: dict = {}
        self.status_rx_mono = 0.0
        self.targets: OrderedDict[str, dict] = OrderedDict()
        self.events: deque = deque(maxlen=_MAX_EVENTS)
        self.event_faults: list[dict] = []  # fault events since the last status (shown at once)
        self.anchor: dict | None = None
        self.frame_seq = 0
        self.rows_in = 0

    # -- sink side (Zenoh threads) ----------------------------------------------------------------
    def on_batch(self, axis: str, b: TelemetryBatch) -> None:
        rows = b.rows
        t = b.t_s
        ticks = b.ticks
        with self._lock:
            self.rows_in += b.row_count
            if self._stream.get(axis) != b.stream_id:  # a new publisher (daemon restarted): its time restarts
                self._stream[axis] = b.stream_id
                self._next_t[axis] = -1.0
            nxt = self._next_t[axis]
            pend = self._pending[axis]
            i = int(np.searchsorted(t, nxt))  # only the rows the decimation keeps are touched in Python
            while i < b.row_count:
                pend.append(self._row(int(ticks[i]), float(t[i]), rows[i]))
                nxt = float(t[i]) + self.period_s
                i = int(np.searchsorted(t, nxt))
            self._next_t[axis] = nxt
            self.latest[axis] = self._row(int(ticks[-1]), float(t[-1]), rows[-1])
            # status has the full anchor; this until then
            if b.loop_start_utc_ns and (self.anchor is None or
                                        self.anchor.get("loop_start_utc_ns") != b.loop_start_utc_ns):
                self.anchor = {"loop_start_utc_ns": b.loop_start_utc_ns, "loop_start_mono_ns": b.loop_start_mono_ns}

    @staticmethod
    def _row(tick: int, t_s: float, r) -> dict:
        values = {f: float(r[j]) for f, j in _IX.items()}
        state = int(values["state"])
        return {**values, "state": state, "state_name": C.state_name(state),
                "error_m": values["desired_position_m"] - values["position_m"], "tick": tick, "t_s": t_s}

    def on_event(self, ev: dict) -> None:
        with self._lock:
            self.events.append(ev)
            kind, tid = ev.get("kind"), ev.get("target_id")
            data = ev.get("data") or {}
            if kind == "fault":
                self.event_faults.append({"axis": ev.get("axis"), "code": data.get("code"),
                                          "message": data.get("message") or str(data), "t_s": ev.get("t_s")})
            if tid is None:
                return
            r = self.targets.get(tid)
            if r is None:
                if kind not in ("accepted", "rejected"):
                    return
                r = self.targets[tid] = {"id": tid, "t_s": ev.get("t_s"), "outcome": "pending"}
                while len(self.targets) > _MAX_TARGETS:
                    self.targets.popitem(last=False)
            if kind == "accepted":
                r.update(positions_m=data.get("positions_m"), planned_duration_s=data.get("planned_duration_s"))
            elif kind == "rejected":
                r.update(outcome="rejected", reason=data.get("reason"))
            elif kind == "in_position":
                axes = data.get("axes") or {}
                errs = [abs(a.get("final_error_m", 0.0)) for a in axes.values() if isinstance(a, dict)]
                r.update(outcome="in position", time_to_in_position_s=data.get("time_to_in_position_s"),
                         final_error_m=max(errs) if errs else None)
            elif kind == "aborted":
                r.update(outcome="aborted", reason=data.get("reason"))

    def on_status(self, st: dict) -> None:
        with self._lock:
            self.status = st
            self.status_rx_mono = time.monotonic()
            self.event_faults = []  # the status's own list is now the newer truth
            if st.get("time"):
                self.anchor = st["time"]

    # -- web side ---------------------------------------------------------------------------------
    def frame(self) -> dict:
        """The next push to the page: decimated rows since the last call, and the current state."""
        with self._lock:
            self.frame_seq += 1
            rows = self._pending
            self._pending = {a: [] for a in self.axes}
            st = self.status
            faults = list(st.get("faults") or [])
            known = {(f.get("axis"), f.get("code")) for f in faults}
            faults += [f for f in self.event_faults if (f["axis"], f["code"]) not in known]
            return {"type": "frame", "seq": self.frame_seq, "axes": list(self.axes),
                    "rows": {a: [[r["t_s"], r["position_m"], r["desired_position_m"], r["error_m"], r["current_A"]]
                                 for r in rows[a]] for a in self.axes},
                    "latest": dict(self.latest), "machine_state": st.get("state"),
                    "axis_states": {a: (st.get("axes") or {}).get(a, {}).get("state") or
                                    (self.latest.get(a) or {}).get("state_name") for a in self.axes},
                    "controller": {a: (st.get("axes") or {}).get(a, {}).get("controller") for a in self.axes},
                    "faults": faults, "loop": st.get("loop"), "lockstep": st.get("lockstep"),
                    "status_age_s": (time.monotonic() - self.status_rx_mono) if self.status_rx_mono else None,
                    "targets": list(reversed(self.targets.values())), "time": self.anchor}
