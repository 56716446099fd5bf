"""Item 7: the loop's wall-clock anchor. Taken once when the loop starts (never per tick), it puts
loop time in UTC and on CLOCK_MONOTONIC; status, events and the decimated telemetry carry it."""

from __future__ import annotations

import threading
import time

import pytest

import hal
from daemon.config import load_config
from daemon.net.messages import event_json, telemetry_json
from daemon.runtime.api import Event
from daemon.runtime.daemon import Daemon
from daemon.runtime.loop import ControlLoop
from daemon.runtime.telemetry import row_width
from daemon.timing.anchor import TimeAnchor, anchor_for, iso_utc
from daemon.timing.clock import RealTimeClock

pytestmark = pytest.mark.timeout(60)


class RealTimeEmbedded(hal.HalBackend):
    """The embedded plant presented as a real-time backend, so the loop runs on its RealTimeClock."""

    name = "embedded-rt"
    lockstep = False

    def __init__(self, axes, period):
        super().__init__(axes, {}, period)
        self.inner = hal.create("embedded", axes, {}, period)

    def open(self):
        self.inner.open()
        self.is_open = True

    def read(self):
        return self.inner.read()

    def write(self, commands):
        self.inner.write(commands)

    def safe(self):
        self.inner.safe()

    def close(self):
        self.inner.close()

    def calibration(self, axis):
        return self.inner.calibration(axis)


def test_real_time_loop_anchors_its_time_zero_in_utc_and_monotonic():
    cfg = load_config()
    b = RealTimeEmbedded(list(cfg.axes), cfg.sample_period_s)
    b.open()
    clock = RealTimeClock(cfg.sample_period_s)
    loop = ControlLoop(cfg, b, clock)
    assert loop.telemetry.anchor is None
    wall_before = time.time_ns()
    th = threading.Thread(target=loop.run, daemon=True)
    th.start()
    time.sleep(0.15)
    loop.request_stop()
    th.join(5.0)
    wall_after = time.time_ns()
    a = loop.telemetry.anchor
    assert isinstance(a, TimeAnchor) and not a.simulated
    assert a.mono_ns == clock.t0_ns  # the same instant the deadlines count from
    # UTC - MONOTONIC of the anchor is the machine's own offset between the two clocks
    offset_now = time.time_ns() - time.monotonic_ns()
    assert abs((a.utc_ns - a.mono_ns) - offset_now) < 2_000_000
    assert wall_before - 1_000_000 <= a.utc_ns <= wall_after
    # the last row's loop time lands in UTC inside the test's own wall-clock window
    rows, _, _ = loop.telemetry.read(0)
    assert len(rows) > 20
    assert wall_before <= a.utc_ns_at(float(rows[-1, 1])) <= wall_after + 2_000_000
    assert iso_utc(a.utc_ns).endswith("Z") and iso_utc(a.utc_ns)[:4] == time.strftime("%Y", time.gmtime())


def test_lockstep_daemon_status_says_simulated_and_events_carry_no_false_utc():
    cfg = load_config()
    d = Daemon(cfg, hal.create("embedded", list(cfg.axes), {}, cfg.sample_period_s))
    d.open()
    assert d.status()["time"] is None  # not started: no anchor yet, and none invented
    d.start_loop(until_s=0.05)
    d._thread.join(5.0)
    st = d.status()["time"]
    assert st["simulated"] is True and st["loop_start_mono_ns"] == 0
    assert abs(st["loop_start_utc_ns"] - time.time_ns()) < 30e9
    ev = event_json(Event("in_position", 0.04, "t1", None, {}), 1, anchor=d.telemetry.anchor)
    assert ev["t_utc_ns"] is None and ev["loop_start_utc_ns"] == st["loop_start_utc_ns"]
    d.close()


def test_events_and_telemetry_json_place_loop_time_in_utc():
    a = anchor_for(time.monotonic_ns() - 2_000_000_000)  # a loop that started 2 s ago
    ev = event_json(Event("fault", 1.5, None, "x", {}), 7, anchor=a)
    assert ev["t_utc_ns"] == a.utc_ns + 1_500_000_000 and ev["loop_start_utc_ns"] == a.utc_ns
    assert abs(a.utc_ns + 2_000_000_000 - time.time_ns()) < 50_000_000
    row = [123.0, 0.123] + [0.0] * (row_width(2) - 2)  # the pin table's row, not a counted one
    assert telemetry_json(row, ("x", "y"), a)["t_utc_ns"] == a.utc_ns + 123_000_000
    assert telemetry_json(row, ("x", "y"))["t_utc_ns"] is None
