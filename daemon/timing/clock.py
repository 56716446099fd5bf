"""The loop's time base: one interface, a real-time clock for the daemon and a lockstep clock for HIL.

Per tick the loop does::

    t_s = clock.wait_next()   # block until this tick's deadline; seconds since clock start
    ...compute, I/O...
    clock.end_compute()       # record compute time (end - wake)

``RealTimeClock`` keeps absolute deadlines, deadline_k = t0 + k * period on CLOCK_MONOTONIC, so
errors never accumulate (a loop of ``sleep(period)`` drifts by every wake latency and every
compute time). When a tick runs past one or more deadlines, those are skipped, not replayed: k
jumps to the next deadline still in the future, and ``skipped_deadlines`` counts the ones lost.
Replaying them would burst several ticks back to back, which for a valve loop means a few
sub-millisecond sample intervals that the observer's fixed-dt model does not expect.

``tick_index`` is k, the deadline index, so ``deadline_s() == tick_index * period_s`` even after a
skip; ``ticks`` counts the ticks actually run. ``LockstepClock`` has the same meaning with simulated
time: it never sleeps, never skips.

Neither clock allocates per tick beyond small ints and floats (no containers grow, no strings,
no logging): figures go into two preallocated ``LatencyHistogram``s, read off the tick path.
"""

from __future__ import annotations

import time

from daemon.timing.histogram import LatencyHistogram


class RealTimeClock:
    """Absolute-deadline sleeping clock with an optional busy-wait tail.

    ``busy_wait_s`` > 0: sleep until deadline - busy_wait_s, then spin on the clock until the
    deadline. It trades a core's worth of CPU (busy_wait_s / period_s of it) for a wake that does
    not depend on the scheduler's wake-up latency, as long as the sleep itself woke in time. The
    spin holds the GIL, so other Python threads of the process wait for it.

    ``time_ns`` and ``sleep`` are injectable so tests can drive the skip logic on a fake clock.
    """

    simulated = False

    __slots__ = ("period_s", "period_ns", "busy_wait_ns", "tick_index", "ticks", "overruns",
                 "skipped_deadlines", "wake_latency", "compute_time", "_t0_ns", "_started",
                 "_wake_ns", "_time_ns", "_sleep")

    def __init__(self, period_s: float, busy_wait_s: float = 0.0, *, time_ns=time.monotonic_ns,
                 sleep=time.sleep, histogram_range_s: float = 0.020) -> None:
        if period_s <= 0.0:
            raise ValueError("period_s must be > 0")
        if not 0.0 <= busy_wait_s < period_s:
            raise ValueError("busy_wait_s must be in [0, period_s)")
        self.period_s = period_s
        self.period_ns = int(round(period_s * 1e9))
        self.busy_wait_ns = int(round(busy_wait_s * 1e9))
        self.wake_latency = LatencyHistogram(range_ns=int(histogram_range_s * 1e9))  # wake - deadline
        self.compute_time = LatencyHistogram(range_ns=int(histogram_range_s * 1e9))  # end_compute - wake
        self._time_ns = time_ns
        self._sleep = sleep
        self._started = False
        self._t0_ns = 0
        self._wake_ns = 0
        self.tick_index = 0  # k of the last deadline waited for; 0 before the first tick
        self.ticks = 0  # ticks actually run (wait_next returns)
        self.overruns = 0  # times wait_next found its next deadline already past
        self.skipped_deadlines = 0  # deadlines dropped by those overruns

    def start(self) -> None:
        """Set t0 = now. The first tick is at t0 + period. Called by the first wait_next if not before."""
        self._t0_ns = self._time_ns()
        self._started = True
        self.tick_index = 0

    @property
    def t0_ns(self) -> int:
        """The start instant on the clock's time base (CLOCK_MONOTONIC unless injected)."""
        return self._t0_ns

    def now_s(self) -> float:
        """Seconds since start (0.0 before start)."""
        if not self._started:
            return 0.0
        return (self._time_ns() - self._t0_ns) * 1e-9

    def deadline_s(self) -> float:
        """Scheduled time of the current tick, seconds since start: the jitter-free sample time."""
        return self.tick_index * self.period_s

    def wait_next(self) -> float:
        """Block until the next deadline still ahead; return the wake time (seconds since start)."""
        if not self._started:
            self.start()
        now = self._time_ns()
        k = self.tick_index + 1
        deadline = self._t0_ns + k * self.period_ns
        if now >= deadline:
            # Late for deadline k already: jump to the first deadline strictly in the future.
            skip = (now - deadline) // self.period_ns + 1
            self.overruns += 1
            self.skipped_deadlines += skip
            k += skip
            deadline += skip * self.period_ns
        wake_at = deadline - self.busy_wait_ns
        remaining = wake_at - now
        if remaining > 0:
            self._sleep(remaining * 1e-9)
        now = self._time_ns()
        if self.busy_wait_ns:
            while now < deadline:
                now = self._time_ns()
        self.tick_index = k
        self.ticks += 1
        self._wake_ns = now
        self.wake_latency.record_ns(now - deadline)
        return (now - self._t0_ns) * 1e-9

    def end_compute(self) -> None:
        """Record this tick's compute time (now - wake)."""
        self.compute_time.record_ns(self._time_ns() - self._wake_ns)


class LockstepClock:
    """Simulated time for HIL against a lockstep emulator: one period per tick, no sleeping.

    Time is tick_index * period_s (a product, not a running sum, so it does not drift in floating
    point), or, with ``sim_time_s``, the simulation's own time of the sample the tick will read (as a
    ros2_control node with ``use_sim_time`` takes the simulator's clock): the experiments use that, so
    the reference is evaluated on the plant's clock. Compute time is still real (monotonic), so a
    lockstep run shows what a tick costs.
    """

    #: Time stands still while the loop computes (the loop and the daemon branch on this).
    simulated = True

    __slots__ = ("period_s", "tick_index", "ticks", "overruns", "skipped_deadlines", "wake_latency",
                 "compute_time", "_wake_ns", "_time_ns", "_sim_time_s", "_t_s")

    def __init__(self, period_s: float, *, time_ns=time.monotonic_ns, histogram_range_s: float = 0.020,
                 sim_time_s=None) -> None:
        if period_s <= 0.0:
            raise ValueError("period_s must be > 0")
        self.period_s = period_s
        self.tick_index = 0
        self.ticks = 0
        self.overruns = 0  # always 0: simulated time waits for the loop
        self.skipped_deadlines = 0
        self.wake_latency = LatencyHistogram(range_ns=int(histogram_range_s * 1e9))  # stays empty
        self.compute_time = LatencyHistogram(range_ns=int(histogram_range_s * 1e9))
        self._time_ns = time_ns
        self._wake_ns = 0
        self._sim_time_s = sim_time_s
        self._t_s = 0.0

    def start(self) -> None:
        self.tick_index = 0

    def now_s(self) -> float:
        return self.tick_index * self.period_s if self._sim_time_s is None else self._t_s

    def deadline_s(self) -> float:
        return self.tick_index * self.period_s

    def wait_next(self) -> float:
        self.tick_index += 1
        self.ticks += 1
        self._wake_ns = self._time_ns()
        if self._sim_time_s is None:
            return self.tick_index * self.period_s
        self._t_s = t = self._sim_time_s()
        return t

    def end_compute(self) -> None:
        self.compute_time.record_ns(self._time_ns() - self._wake_ns)
