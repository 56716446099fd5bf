"""A recording tells skipped loop deadlines from lost rows (issue 10, minor).

The loop runs on the embedded plant with a ``RealTimeClock`` on a fake time base that stalls on
chosen ticks, so the clock skips deadlines exactly where the test says; the recorder's
``skipped_ticks`` column must show each skip on the row after it, and ``lost_rows`` rows it lost
because it read too late, never one for the other.
"""

from __future__ import annotations

import csv

import pytest

import hal
from daemon.config import load_config
from daemon.runtime.loop import ControlLoop
from daemon.runtime.recorder import CsvRecorder
from daemon.runtime.telemetry import TelemetryRing
from daemon.timing.clock import RealTimeClock


class _Log:
    def __init__(self) -> None:
        self.lines: list[tuple[str, dict]] = []

    def info(self, event, **kw) -> None:
        self.lines.append((event, kw))

    warning = info


class _FakeTime:
    """CLOCK_MONOTONIC stand-in: ``sleep`` advances it exactly; ``stall_ns`` adds a late tick."""

    def __init__(self) -> None:
        self.now_ns = 0

    def time_ns(self) -> int:
        return self.now_ns

    def sleep(self, s: float) -> None:
        self.now_ns += int(round(s * 1e9))


def _loop(capacity: int = 4096):
    cfg = load_config()
    b = hal.create("embedded", list(cfg.axes), {}, cfg.sample_period_s)
    b.open()
    ft = _FakeTime()
    clock = RealTimeClock(cfg.sample_period_s, time_ns=ft.time_ns, sleep=ft.sleep)
    loop = ControlLoop(cfg, b, clock, telemetry=TelemetryRing(b.axes, capacity))
    return loop, ft, b


def _run(loop, ft, n: int, stalls: dict[int, float], period_ns: int = 1_000_000) -> None:
    """``n`` ticks; after tick i (1-based count of ticks run) the compute takes ``stalls[i]`` periods."""
    clock = loop.clock
    for i in range(1, n + 1):
        loop.tick(clock.wait_next())
        clock.end_compute()
        if i in stalls:
            ft.now_ns += int(stalls[i] * period_ns)


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def test_skipped_deadlines_are_marked_on_the_row_after_them(tmp_path):
    loop, ft, b = _loop()
    rec = CsvRecorder(loop.telemetry, tmp_path / "rec.csv", False, _Log())
    rec.start(background=False)
    try:
        _run(loop, ft, 100, {10: 3.5, 40: 1.2, 70: 7.9})
        rec.flush()
    finally:
        rec.close()
        b.close()
    rows = _rows(tmp_path / "rec.csv")
    assert len(rows) == 100 and {"skipped_ticks", "lost_rows"} <= set(rows[0])
    ticks = [int(r["tick"]) for r in rows]
    skipped = [int(r["skipped_ticks"]) for r in rows]
    # 3.5 periods after tick 10: deadlines 11..13 are skipped, tick 14 runs next and carries 3; the
    # 40th tick run is tick 43, 1.2 periods skip 44; the 70th is tick 74, 7.9 periods skip 75..81.
    marked = {ticks[i]: s for i, s in enumerate(skipped) if s}
    assert marked == {14: 3, 45: 1, 82: 7}
    assert sum(skipped) == loop.clock.skipped_deadlines == rec.skipped_ticks > 0
    assert all(int(r["lost_rows"]) == 0 for r in rows)
    # Every gap in the tick column is explained by the mark on the row after it.
    for i in range(1, len(rows)):
        assert ticks[i] - ticks[i - 1] - 1 == skipped[i]
    assert len([s for s in skipped if s]) == 3


def test_rows_lost_by_a_late_reader_are_marked_as_lost_not_skipped(tmp_path):
    loop, ft, b = _loop(capacity=64)
    rec = CsvRecorder(loop.telemetry, tmp_path / "rec.csv", False, _Log())
    rec.start(background=False)
    try:
        _run(loop, ft, 20, {})
        rec.flush()
        _run(loop, ft, 200, {150: 2.5})  # more than the ring holds before the next flush; one stall
        rec.flush()
    finally:
        rec.close()
        b.close()
    rows = _rows(tmp_path / "rec.csv")
    lost = [int(r["lost_rows"]) for r in rows]
    skipped = [int(r["skipped_ticks"]) for r in rows]
    ticks = [int(r["tick"]) for r in rows]
    assert sum(lost) == rec.lost > 0 and lost.count(0) == len(rows) - 1
    i = lost.index(rec.lost)
    assert ticks[i] - ticks[i - 1] - 1 == rec.lost + skipped[i]
    assert sum(skipped) == loop.clock.skipped_deadlines == 2  # the stall's 2 deadlines, not the lost rows
    assert len(rows) + rec.lost + sum(skipped) == ticks[-1]


@pytest.mark.parametrize("start_after", [0, 30])
def test_the_first_row_of_a_recording_started_late_is_not_marked_by_what_came_before(tmp_path, start_after):
    loop, ft, b = _loop()
    _run(loop, ft, start_after, {5: 2.5} if start_after else {})
    rec = CsvRecorder(loop.telemetry, tmp_path / "rec.csv", False, _Log())
    rec.start(background=False)
    try:
        _run(loop, ft, 10, {})
        rec.flush()
    finally:
        rec.close()
        b.close()
    rows = _rows(tmp_path / "rec.csv")
    assert [int(r["skipped_ticks"]) for r in rows] == [0] * 10
