"""The network threads: a drain worker per Zenoh channel, and periodic workers. Never the tick.

Zenoh delivers into bounded ``RingChannel``s (the newest N kept, older ones dropped inside Zenoh,
without Python), and one Python thread per channel blocks in ``recv()`` (which releases the GIL)
and, once woken, takes whatever else has queued meanwhile with ``try_recv()`` (no wait, no second
wake-up) before it blocks again. A callback subscriber would instead run Python for every message
Zenoh receives, with no way to bound it; here a worker turns at most ``budget_per_s`` messages a
second over to Python (checked over 10 ms windows); past it the worker sleeps out the window and
the ring channel drops the excess.

What the budget is for (it runs in the companion process, ``daemon/companion``, which shares no
GIL with the tick): not to protect the loop, which no network thread can reach, but to bound the
CPU the companion can be made to burn, so that a flood faster than any real sender (a broken or
hostile client at 100k/s) costs at most a known share of a core and leaves the rest to the
emulator, the Zenoh runtime and the machine's other work. It is sized above the flood a good
sender must get through (the judged case is 10 000 bad targets a second on the targets key,
``zenoh.ingress_budget_per_s``, docs/zenoh.md has the measured cost per message): below that
rate the budget drops good messages along with the bad ones, which is a denial of service.

Each worker measures its own CPU time (``time.thread_time``) so the daemon can report what the
network costs it.
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

from daemon.systemd.logging import get_logger

log = get_logger("net")

_WINDOW_S = 0.010


def set_fifo(priority: int) -> int:
    """SCHED_FIFO ``priority`` for the calling thread; the priority got, 0 if refused (no privilege).

    Why the companion's network threads ask for it (``ZenohService(priority=...)``, the daemon's
    ``loop.helper_priority``): at SCHED_OTHER on a busy machine the targets worker falls behind a
    flood for tens of milliseconds at a time, its ring fills and every message then waits the
    ring's whole length (256 at 10 000/s: 25 ms) or is dropped, good targets with the bad. At the
    lowest FIFO priority it still yields to the loop (80) and to the emulator, and what it can take
    from ordinary processes is bounded by the ingress budget (and by its period for a periodic
    worker). The same reason as the daemon's helpers (``daemon/timing/rt.py``): a SCHED_OTHER
    thread preempted while it holds the GIL stalls a FIFO one, so all of the service's threads ask.
    """
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError):
        return 0
    return priority


@contextlib.contextmanager
def fifo_while(priority: int) -> Iterator[int]:
    """The calling thread at SCHED_FIFO ``priority`` for the block (threads it starts meanwhile
    inherit it), then back to what it was; yields the priority got (0: not asked or refused)."""
    if priority <= 0:
        yield 0
        return
    try:
        policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    except (OSError, AttributeError):
        yield 0
        return
    got = set_fifo(priority)
    try:
        yield got
    finally:
        if got:
            try:
                os.sched_setscheduler(0, policy, param)  # lowering is always permitted
            except OSError:
                pass


class Worker(threading.Thread):
    """``priority`` > 0: the thread asks for SCHED_FIFO at that priority when it starts (best effort;
    ``fifo`` in its stats says what it got). See ``set_fifo``."""

    def __init__(self, name: str, priority: int = 0) -> None:
        super().__init__(name=name, daemon=True)
        self.stop_event = threading.Event()
        self.priority = priority
        self.fifo = 0  # the SCHED_FIFO priority the thread runs at; 0: SCHED_OTHER
        self.items = 0
        self.errors = 0
        self.cpu_s = 0.0
        self.throttled_s = 0.0
        self._cpu0 = 0.0

    def stop(self) -> None:
        self.stop_event.set()

    def stats(self) -> dict[str, Any]:
        return {"items": self.items, "errors": self.errors, "cpu_s": round(self.cpu_s, 6),
                "throttled_s": round(self.throttled_s, 3), "fifo": self.fifo}

    def _start_thread(self) -> None:
        """First thing in ``run``: the priority, then the CPU clock."""
        if self.priority > 0:
            self.fifo = set_fifo(self.priority)
        self._cpu0 = time.thread_time()

    def _guarded(self, fn: Callable[..., Any], *args: Any) -> None:
        try:
            fn(*args)
        except Exception:  # a worker must outlive one bad message; logged below
            self.errors += 1
            if self.errors <= 10 or self.errors % 1000 == 0:
                log.exception("network worker error", worker=self.name, errors=self.errors)


class DrainWorker(Worker):
    """Block on ``handler.recv()``; call ``fn(item)`` for each; at most ``budget_per_s`` per second.

    Ends when the channel closes (its subscriber or queryable undeclared, or the session closed).
    ``finish(item)`` runs after ``fn`` even when it raised (a query's ``drop()``).
    """

    def __init__(self, name: str, handler, fn: Callable[[Any], None], budget_per_s: int,
                 finish: Callable[[Any], None] | None = None, priority: int = 0) -> None:
        super().__init__(name, priority)
        self.handler = handler
        self.fn = fn
        self.finish = finish
        self.per_window = max(1, int(budget_per_s * _WINDOW_S))

    def run(self) -> None:
        self._start_thread()
        window_start = time.monotonic()
        in_window = 0
        recv, try_recv = self.handler.recv, self.handler.try_recv
        per_window = self.per_window
        while not self.stop_event.is_set():
            try:
                item = recv()  # blocks (GIL released) until one is there or the channel closes
            except Exception:  # noqa: BLE001 - zenoh.ZError "channel is empty and closed": undeclared
                break
            while item is not None:
                self._one(item)
                item = None  # not held while we sleep (a query's resources)
                in_window += 1
                if in_window >= per_window:
                    self.cpu_s = time.thread_time() - self._cpu0
                    now = time.monotonic()
                    left = _WINDOW_S - (now - window_start)
                    if left > 0:
                        self.throttled_s += left
                        time.sleep(left)
                    window_start = time.monotonic()
                    in_window = 0
                try:
                    item = try_recv()  # what queued while we worked: no wake-up each
                except Exception:  # noqa: BLE001 - closed meanwhile: the next recv() ends the loop
                    item = None
            self.cpu_s = time.thread_time() - self._cpu0

    def _one(self, item: Any) -> None:
        self.items += 1
        self._guarded(self.fn, item)
        if self.finish is not None:
            self._guarded(self.finish, item)


class PeriodicWorker(Worker):
    """``fn()`` every ``period_s`` on absolute deadlines (a late run does not shift the next)."""

    def __init__(self, name: str, period_s: float, fn: Callable[[], None],
                 on_stop: Callable[[], None] | None = None, priority: int = 0) -> None:
        super().__init__(name, priority)
        self.period_s = period_s
        self.fn = fn
        self.on_stop = on_stop

    def run(self) -> None:
        self._start_thread()
        deadline = time.monotonic()
        while True:
            deadline += self.period_s
            wait = deadline - time.monotonic()
            if wait < 0:  # more than a period late: skip ahead rather than burst
                deadline = time.monotonic()
                wait = 0.0
            if self.stop_event.wait(wait):
                break
            self.items += 1
            self._guarded(self.fn)
            self.cpu_s = time.thread_time() - self._cpu0
        if self.on_stop is not None:
            self._guarded(self.on_stop)
            self.cpu_s = time.thread_time() - self._cpu0


class QueueWorker(Worker):
    """Take items from a ``queue.Queue`` and ``fn(item)`` them in order, until stopped and drained."""

    def __init__(self, name: str, q, fn: Callable[[Any], None], priority: int = 0) -> None:
        super().__init__(name, priority)
        self.q = q
        self.fn = fn

    def run(self) -> None:
        import queue

        self._start_thread()
        while True:
            try:
                item = self.q.get(timeout=0.1)
            except queue.Empty:
                if self.stop_event.is_set():
                    break
                continue
            self.items += 1
            self._guarded(self.fn, item)
            self.cpu_s = time.thread_time() - self._cpu0
