"""How long the garbage collector stops the process, per generation.

A collection holds the GIL, so whichever thread triggers it, the loop thread waits it out. This
watches every collection through ``gc.callbacks`` (a call and a clock read at start and stop:
cheap enough to leave on) and keeps counts and the longest pause per generation, for the timing
summary. ``take()`` returns the figures since the last ``take()`` and starts a new interval.
"""

from __future__ import annotations

import gc
import time


class GcWatch:
    def __init__(self) -> None:
        self._t0 = 0
        self.count = [0, 0, 0]
        self.max_ns = [0, 0, 0]
        self._installed = False

    def _callback(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._t0 = time.monotonic_ns()
            return
        g = info.get("generation", 0)
        d = time.monotonic_ns() - self._t0
        self.count[g] += 1
        if d > self.max_ns[g]:
            self.max_ns[g] = d

    def install(self) -> GcWatch:
        if not self._installed:
            gc.callbacks.append(self._callback)
            self._installed = True
        return self

    def remove(self) -> None:
        if self._installed:
            gc.callbacks.remove(self._callback)
            self._installed = False

    def take(self) -> dict:
        out: dict[str, float] = {f"gc{g}_count": self.count[g] for g in range(3)}
        out.update({f"gc{g}_max_ms": round(self.max_ns[g] / 1e6, 3) for g in range(3)})
        self.count = [0, 0, 0]
        self.max_ns = [0, 0, 0]
        return out
