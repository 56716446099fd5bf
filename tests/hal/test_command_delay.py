"""``hal.delay.CommandDelay``: the valve currents arrive N writes late; enable and safe() at once."""

from __future__ import annotations

from collections.abc import Sequence

import pytest

from hal import AxisCalibration, HalBackend, SensorSample, ValveCommand
from hal.delay import CommandDelay


class _Recorder(HalBackend):
    """Keeps a copy of every command written."""

    name = "recorder"

    def __init__(self) -> None:
        super().__init__(("x", "y"), {}, 0.001)
        self.lockstep = True
        self.written: list[list[tuple[float, bool]]] = []
        self.safes = 0

    def open(self) -> None:
        self.is_open = True

    def read(self) -> Sequence[SensorSample]:
        return ()

    def write(self, commands: Sequence[ValveCommand]) -> None:
        self.written.append([(c.current_A, c.enable) for c in commands])

    def safe(self) -> None:
        self.safes += 1

    def close(self) -> None:
        self.is_open = False

    def calibration(self, axis: str) -> AxisCalibration:
        return AxisCalibration()


def _cmds(ix: float, iy: float, enable: bool = True) -> list[ValveCommand]:
    return [ValveCommand("x", ix, 0, enable), ValveCommand("y", iy, 0, enable)]


@pytest.mark.parametrize("delay", [0, 1, 2, 3])
def test_currents_arrive_delay_writes_late(delay):
    inner = _Recorder()
    b = CommandDelay(inner, delay)
    b.open()
    assert b.lockstep and b.is_open
    for k in range(8):
        b.write(_cmds(0.001 * (k + 1), -0.001 * (k + 1)))
    for k, row in enumerate(inner.written):
        late = k + 1 - delay
        want = (0.001 * late, -0.001 * late) if late > 0 else (0.0, 0.0)
        assert row == [(pytest.approx(want[0]), True), (pytest.approx(want[1]), True)], k
    assert [(c.current_A, c.enable) for c in b.applied] == inner.written[-1]  # what reached the valve


def test_a_disable_and_safe_reach_the_valve_at_once_and_flush_the_queue():
    inner = _Recorder()
    b = CommandDelay(inner, 2)
    b.open()
    b.write(_cmds(0.005, 0.005))
    b.write(_cmds(0.006, 0.006))
    b.write(_cmds(0.007, 0.007, enable=False))  # disabled now: no current, whatever was queued
    assert inner.written[-1] == [(0.0, False), (0.0, False)]
    b.write(_cmds(0.008, 0.008))  # enabled again: what was queued before the disable never comes out
    assert inner.written[-1] == [(0.0, True), (0.0, True)]
    b.safe()
    assert inner.safes == 1 and all(not c.enable and c.current_A == 0.0 for c in b.applied)
    b.write(_cmds(0.009, 0.009))
    b.write(_cmds(0.010, 0.010))
    assert inner.written[-2:] == [[(0.0, True), (0.0, True)], [(0.0, True), (0.0, True)]]  # 0.008 was flushed
    b.write(_cmds(0.011, 0.011))
    assert inner.written[-1] == [(pytest.approx(0.009), True), (pytest.approx(0.009), True)]
    b.close()
    assert not inner.is_open and not b.is_open


def test_a_negative_delay_is_refused():
    with pytest.raises(ValueError, match="delay_samples must be >= 0"):
        CommandDelay(_Recorder(), -1)
