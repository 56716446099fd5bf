"""The main thread's periodic duties while the loop runs (every ``PERIOD_S``).

* Events: drain the off-tick outbox and the tick's event ring, in that order (an ``accepted`` is
  queued before its move is posted, so it always precedes the move's ``in_position``), turn tick
  records into ``Event``s with formatted messages, log them and give them to the listeners.
* systemd: READY=1 once every axis has left INIT with good samples (a fault before that is a
  failed start: exit 1 so ``Restart=on-failure`` retries); WATCHDOG=1 at half the interval, only
  while the loop is healthy (its thread alive, its tick count advancing, no overrun streak);
  STATUS= whenever the one-line status changes; STOPPING=1 when the stop begins.
* A timing summary every ``summary_interval_s`` (the interval's figures, from histogram diffs).
* Stop: on SIGTERM/SIGINT (or ``--duration-s``) a controlled stop, then safe output, exit 0.
"""

from __future__ import annotations

import threading
import time
from typing import Any

from daemon.runtime.api import Event
from daemon.runtime.daemon import Daemon
from daemon.runtime.events import AbortReason, TickEvent
from daemon.runtime.faults import FaultCode, fault_message
from daemon.runtime.states import AxisState, machine_state
from daemon.systemd.sdnotify import Notifier
from daemon.timing.gcwatch import GcWatch
from daemon.timing.histogram import US

PERIOD_S = 0.02


class Supervisor:
    def __init__(self, daemon: Daemon, notifier: Notifier, log: Any) -> None:
        self.d = daemon
        self.notifier = notifier
        self.log = log
        self.ready = False
        self.stop = threading.Event()
        self.stop_reason = ""
        self._ev_cursor = 0
        self._in_pos: dict[int, dict[str, Any]] = {}
        self._status_text = ""
        self._last_ping_ticks = -1
        self._next_ping = 0.0
        self._next_summary = 0.0
        self._wake_bins = None
        self._compute_bins = None
        self._summary_overruns = 0
        self.gc_watch = GcWatch().install()

    def request_stop(self, reason: str) -> None:
        self.stop_reason = reason
        self.stop.set()

    # -- events -----------------------------------------------------------------------------------
    def dispatch(self, ev: Event) -> None:
        log = self.log
        data = ev.data
        if ev.kind == "fault":
            log.error("fault", axis=ev.axis, code=data["code"], message=data["message"], t_s=round(ev.t_s, 4))
        elif ev.kind in ("rejected", "aborted"):
            log.warning(ev.kind, target_id=ev.target_id, axis=ev.axis, **data)
        elif ev.kind == "state":
            log.info("state", axis=ev.axis, **data)
        else:
            log.info(ev.kind, target_id=ev.target_id, axis=ev.axis, **data)
        for cb in self.d.listeners:
            try:
                cb(ev)
            except Exception:  # logged: a listener's bug must not stop the supervisor
                log.exception("event listener failed", listener=repr(cb))

    def _tick_events(self) -> None:
        loop = self.d.loop
        assert loop is not None
        records, self._ev_cursor, lost = loop.events.drain(self._ev_cursor)
        if lost:
            self.log.warning("events lost", count=lost)
        names = self.d.axes
        ids = self.d.target_ids
        for kind, t_s, axis, code, serial, a, b, c, detail in records:
            ax = names[axis] if axis >= 0 else None
            tid = ids.get(serial) if serial else None
            if kind == TickEvent.STATE:
                self.dispatch(Event("state", t_s, None, ax, {"state": AxisState(code).name,
                                                            "machine": machine_state(loop.states()).name}))
            elif kind == TickEvent.FAULT:
                slot = loop.slots[axis]
                self.dispatch(Event("fault", t_s, None, ax, {
                    "code": FaultCode(code).label, "message": fault_message(code, a, b, detail),
                    "t_mono_s": slot.fault_mono_s}))
            elif kind == TickEvent.AXIS_IN_POSITION:
                assert ax is not None  # the tick files an axis's in-position under that axis
                self._in_pos.setdefault(serial, {})[ax] = {
                    "final_error_m": a, "settle_time_s": b, "peak_following_error_m": c}
            elif kind == TickEvent.IN_POSITION:
                axes = self._in_pos.pop(serial, {})
                self.dispatch(Event("in_position", t_s, tid, None, {"time_to_in_position_s": a, "axes": axes}))
                ids.pop(serial, None)
            elif kind == TickEvent.ABORTED:
                self._in_pos.pop(serial, None)
                why: dict[str, object] = {"reason": AbortReason(code).name.lower()}
                if code == AbortReason.NOT_SETTLED:
                    why["error_m"] = a  # measured minus target, when it gave up waiting
                self.dispatch(Event("aborted", t_s, tid, ax, why))
            elif kind == TickEvent.RESET:
                self.dispatch(Event("reset", t_s, None, ax, {"cleared": bool(code)}))
            elif kind == TickEvent.LATE:
                self.log.debug("move planned late, replanning", serial=serial)

    def drain_events(self) -> None:
        out = self.d.outbox
        while not out.empty():
            self.dispatch(out.get_nowait())
        self._tick_events()

    # -- systemd and the log ----------------------------------------------------------------------
    def status_line(self) -> str:
        st = self.d.status()
        axes = ", ".join(f"{n} {a['state']}" for n, a in st["axes"].items())
        faults = "; ".join(f"{f['axis']}: {f['code']}" for f in st["faults"]) or "none"
        face = st.get("face")
        lost = "; network face lost" if face is not None and face["state"] == "lost" else ""
        return f"{st['state']}: {axes}; faults: {faults}{lost}"

    def _watchdog(self, now: float) -> None:
        interval = self.notifier.watchdog_interval_s()
        if interval is None or now < self._next_ping:
            return
        loop = self.d.loop
        assert loop is not None
        ticks = loop.tick_count
        healthy = self.d.loop_alive and ticks != self._last_ping_ticks and loop.overrun_streak < loop.overrun_limit
        if healthy:
            self.notifier.watchdog()
            self._last_ping_ticks = ticks
            self._next_ping = now + interval / 2.0

    def summary(self, final: bool = False) -> dict[str, Any]:
        loop = self.d.loop
        assert loop is not None
        clock = loop.clock
        wake = clock.wake_latency.since(self._wake_bins)
        comp = clock.compute_time.since(self._compute_bins)
        self._wake_bins = clock.wake_latency.bins_copy()
        self._compute_bins = clock.compute_time.bins_copy()
        overruns = clock.overruns - self._summary_overruns
        self._summary_overruns = clock.overruns
        fig = {
            "ticks": comp.count, "overruns": overruns, "skipped_deadlines_total": clock.skipped_deadlines,
            "wake_p50_us": wake.percentile(50) / US, "wake_p99_us": wake.percentile(99) / US,
            "wake_max_us": wake.max_ns / US, "compute_p50_us": comp.percentile(50) / US,
            "compute_p99_us": comp.percentile(99) / US, "compute_max_us": comp.max_ns / US,
            "hal_errors": loop.hal_errors, "state": machine_state(loop.states()).name,
            **self.gc_watch.take(),
        }
        self.log.info("timing summary" if not final else "final timing summary", **fig)
        return fig

    # -- the main loop ----------------------------------------------------------------------------
    def run(self, duration_s: float | None = None, auto_enable: bool = False) -> int:
        d = self.d
        loop = d.loop
        assert loop is not None
        start = time.monotonic()
        self._next_summary = start + d.cfg.loop.summary_interval_s
        startup_deadline = start + d.cfg.loop.startup_timeout_s + 1.0
        while True:
            now = time.monotonic()
            self.drain_events()
            if not d.loop_alive:
                self.log.critical("control loop stopped unexpectedly", error=repr(d.loop_error))
                self.notifier.status("control loop died: " + repr(d.loop_error))
                return 1
            states = loop.states()
            if not self.ready:
                if AxisState.FAULT in states:
                    for f in d.active_faults():
                        self.log.error("start-up failed", axis=f["axis"], code=f["code"], message=f["message"])
                    self.notifier.status("start-up failed: " + self.status_line())
                    return 1
                face = d.face
                if AxisState.INIT not in states and (face is None or face.up):  # READY: loop and face
                    self.ready = True
                    self.notifier.ready(self.status_line())
                    self.log.info("ready", status=self.status_line(), t_s=round(loop.t_s, 4))
                    if auto_enable:
                        r = d.command("enable")
                        self.log.info("auto-enable", ok=r["ok"], error=r.get("error"))
                elif now > startup_deadline:
                    self.log.error("start-up failed: no good samples in time", status=self.status_line())
                    return 1
            self._watchdog(now)
            line = self.status_line()
            if line != self._status_text:
                self._status_text = line
                self.notifier.status(line)
            if now >= self._next_summary:
                self._next_summary = now + d.cfg.loop.summary_interval_s
                self.summary()
            if duration_s is not None and loop.t_s >= duration_s and not self.stop.is_set():
                self.request_stop(f"--duration-s {duration_s:g} reached")
            if self.stop.is_set():
                return self._stop()
            self.stop.wait(PERIOD_S)

    def _stop(self) -> int:
        d = self.d
        self.notifier.stopping()
        if d.face is not None:
            d.face.respawn = False  # a face lost during the stop stays lost
        self.log.info("stopping", reason=self.stop_reason, status=self.status_line())
        at_rest = d.controlled_stop(d.cfg.loop.stop_timeout_s)
        d.stop_loop()
        self.drain_events()
        self.summary(final=True)
        if not at_rest:
            self.log.warning("controlled stop did not finish in time; valves forced safe",
                             timeout_s=d.cfg.loop.stop_timeout_s)
        self.log.info("stopped", status=self.status_line())
        return 0
