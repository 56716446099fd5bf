"""A backend whose valve currents arrive ``delay_samples`` writes late: a slower loop, on purpose.

The gain certificate covers 0-2 samples of loop delay (a real-time emulator or a machine adds one
or two: the sample's age plus the wire); the delayed hold checks the lockstep plant with that delay
in the loop. The delay is the HAL's, not a copy of the tick: the daemon's one tick
(``ControlLoop``) runs unchanged on top and the delay sits between its ``write()`` and the valve.

Only the current is delayed. ``enable`` reaches the valve at once, and while an axis is disabled
its delayed currents are zero (nothing queued before a disable comes out after it); ``safe()`` is
at once, so a delay never keeps a valve driving that the daemon stopped. Every other capability
is the wrapped backend's.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

from hal.backend import HalBackend
from hal.calibration import AxisCalibration
from hal.sample import SensorSample, ValveCommand
from hal.truth import TruthSample


class CommandDelay(HalBackend):
    """``inner`` (opened or not: ``open()`` opens it) with its valve currents ``delay_samples`` late."""

    name: ClassVar[str] = "command-delay"  # not registered: it wraps a backend opened by name

    def __init__(self, inner: HalBackend, delay_samples: int) -> None:
        if delay_samples < 0:
            raise ValueError(f"delay_samples must be >= 0, not {delay_samples}")
        super().__init__(inner.axes, {}, inner.sample_period_s)
        self.inner = inner
        self.delay_samples = int(delay_samples)
        self.lockstep = inner.lockstep
        self.endpoint = inner.endpoint
        self.is_open = inner.is_open
        #: What reached the valves in the last ``write()`` (preallocated, updated in place).
        self.applied = [ValveCommand(a, 0.0, 0, False) for a in self.axes]
        # A ring of the currents written, one row per write: row k is written now, read back
        # delay_samples writes later (preallocated: nothing allocated per write).
        self._ring = [[0.0] * len(self.axes) for _ in range(max(self.delay_samples, 1))]
        self._k = 0

    # -- lifecycle -------------------------------------------------------------------------------
    def open(self) -> None:
        self.inner.open()
        self.is_open = True

    def read(self) -> Sequence[SensorSample]:
        return self.inner.read()

    def write(self, commands: Sequence[ValveCommand]) -> None:
        out = self.applied
        if self.delay_samples == 0:
            for o, c in zip(out, commands, strict=True):
                o.current_A, o.enable, o.seq = (c.current_A if c.enable else 0.0), c.enable, c.seq
        else:
            ring = self._ring
            row = ring[self._k]
            for i, (o, c) in enumerate(zip(out, commands, strict=True)):
                if c.enable:
                    late = row[i]
                    row[i] = c.current_A
                else:  # disabled: the valve gets nothing now, and nothing queued before comes out later
                    late = 0.0
                    for r in ring:
                        r[i] = 0.0
                o.current_A, o.enable, o.seq = late, c.enable, c.seq
            self._k = (self._k + 1) % self.delay_samples
        self.inner.write(out)

    def safe(self) -> None:
        for row in self._ring:
            for i in range(len(row)):
                row[i] = 0.0
        for o in self.applied:
            o.current_A, o.enable = 0.0, False
        self.inner.safe()

    def close(self) -> None:
        self._closed = True
        self.is_open = False
        try:
            self.inner.close()
        finally:
            self._release()

    def calibration(self, axis: str) -> AxisCalibration:
        return self.inner.calibration(axis)

    # -- the wrapped backend's capabilities ---------------------------------------------------------
    def advance(self) -> None:
        self.inner.advance()

    def truth(self) -> Sequence[TruthSample]:
        return self.inner.truth()

    def faults(self) -> Sequence[str]:
        return self.inner.faults()

    def plant_faults(self) -> Sequence[str]:
        return self.inner.plant_faults()

    def reset_faults(self) -> None:
        self.inner.reset_faults()

    def status(self) -> Mapping[str, Any]:
        return self.inner.status()
