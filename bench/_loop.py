"""The daemon's own loop on the in-process plant, every axis enabled: what the tick benchmarks time.

One place for the set-up that ``plant`` (realtime_factor) and ``telemetry-row`` share, so both time
the same loop; the backend is closed however the benchmark ends.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import hal
from daemon.config import DaemonConfig
from daemon.runtime.loop import ControlLoop
from daemon.runtime.mailbox import Command, CommandKind
from daemon.timing.clock import LockstepClock


@contextlib.contextmanager
def enabled_plant_loop(cfg: DaemonConfig) -> Iterator[tuple[ControlLoop, LockstepClock]]:
    """A lockstep ``ControlLoop`` on the first backend that takes plant options (seed 1), three
    ticks in: INIT -> DISABLED, the enable posted, the enable served."""
    name = next(n for n in hal.available() if hal.backend_class(n).takes_plant_options)
    b = hal.open_backend(name, list(cfg.axes), {"seed": 1}, cfg.sample_period_s)
    try:
        clock = LockstepClock(cfg.sample_period_s)
        loop = ControlLoop(cfg, b, clock)
        for _ in range(2):  # INIT -> DISABLED, then enabled
            loop.tick(clock.wait_next())
            loop.post(Command(CommandKind.ENABLE))
        loop.tick(clock.wait_next())
        yield loop, clock
    finally:
        b.close()
