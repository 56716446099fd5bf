"""The drain worker without Zenoh: it takes a backlog without a wake-up per message, and its
budget still bounds how many messages a second it turns over (daemon/net/workers.py)."""

from __future__ import annotations

import os
import queue
import threading
import time

from daemon.net.workers import DrainWorker


class FakeRing:
    """``recv`` blocks (as Zenoh's does) until an item is there or the ring is closed; ``try_recv``
    never blocks. Counts the calls of each."""

    def __init__(self, items) -> None:
        self.q: queue.Queue = queue.Queue()
        for it in items:
            self.q.put(it)
        self.closed = threading.Event()
        self.recvs = 0
        self.try_recvs = 0

    def recv(self):
        self.recvs += 1
        while True:
            try:
                return self.q.get(timeout=0.01)
            except queue.Empty:
                if self.closed.is_set():
                    raise RuntimeError("channel is empty and closed") from None

    def try_recv(self):
        self.try_recvs += 1
        try:
            return self.q.get_nowait()
        except queue.Empty:
            return None


def _drain(ring: FakeRing, n: int, budget_per_s: int, timeout_s: float = 10.0) -> tuple[DrainWorker, float, list]:
    seen: list = []
    w = DrainWorker("test-drain", ring, seen.append, budget_per_s)
    t0 = time.monotonic()
    w.start()
    deadline = t0 + timeout_s
    while len(seen) < n and time.monotonic() < deadline:
        time.sleep(0.001)
    elapsed = time.monotonic() - t0
    ring.closed.set()
    w.join(2.0)
    assert not w.is_alive()
    return w, elapsed, seen


def test_a_backlog_is_taken_with_try_recv_not_one_wake_up_each():
    """Once it blocked in recv() for every message: a flood cost a wake-up per message."""
    ring = FakeRing(range(2000))
    w, _, seen = _drain(ring, 2000, 100_000)
    assert seen == list(range(2000))  # all of them, in order
    assert w.items == 2000
    assert ring.recvs <= 3, ring.recvs  # one wake-up took the backlog (plus the final one that sees it closed)
    assert ring.try_recvs >= 1999


def test_the_budget_still_bounds_a_worker_that_drains_with_try_recv():
    """1000 queued messages at a budget of 5000/s (50 per 10 ms window) take at least ~0.19 s: the
    budget counts the messages taken by try_recv too, so a flood costs a bounded share of a core."""
    budget = 5000
    ring = FakeRing(range(1000))
    w, elapsed, seen = _drain(ring, 1000, budget)
    assert len(seen) == 1000
    assert w.items <= budget * elapsed + w.per_window, (w.items, elapsed)
    assert w.throttled_s > 0.1


def test_a_worker_can_run_at_the_lowest_fifo_priority():
    """``priority`` makes the worker thread ask for SCHED_FIFO (the companion's threads); without the
    privilege it stays SCHED_OTHER and says so (``fifo`` 0)."""
    got: list = []
    ring = FakeRing([1])
    w = DrainWorker("test-fifo", ring, lambda _x: got.append(os.sched_getscheduler(0)), 1000, priority=1)
    w.start()
    deadline = time.monotonic() + 5.0
    while not got and time.monotonic() < deadline:
        time.sleep(0.001)
    ring.closed.set()
    w.join(2.0)
    assert got
    if w.fifo:
        assert w.fifo == 1 and got[0] == os.SCHED_FIFO and w.stats()["fifo"] == 1
    else:  # no privilege here: it must not pretend
        assert got[0] != os.SCHED_FIFO
