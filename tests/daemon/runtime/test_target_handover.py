"""The accepted event says when the move really started: the tick that applied it, not the start
its plan asked for (the target-latency benchmark's figure stands on it)."""

from __future__ import annotations

import time

from daemon.config import load_config
from daemon.runtime.api import TargetRequest
from daemon.runtime.daemon import Daemon
from tests.daemon.runtime.test_runtime_loop import Tampering, command, ticks


class RealTimeSim(Tampering):
    """The simulated plant on a real-time clock (the loop thread sleeps to its deadlines), so
    targets are planned off the tick and handed over as on the machine, not planned by the tick."""

    lockstep = False


def test_a_plan_that_reaches_the_tick_late_is_reported_at_the_tick_that_applied_it():
    """Planning that outlasts ``target_apply_margin_s`` (a replan under load) hands the tick a move
    whose start has passed; the tick takes it (up to 10 ms late). The event once reported the planned
    start, so the benchmark measured a latency the machine never had."""
    cfg = load_config()
    margin_s = cfg.loop.target_apply_margin_s
    d = Daemon(cfg, RealTimeSim(list(cfg.axes), {}, cfg.sample_period_s))
    d.open()
    ticks(d, 2)
    assert command(d, "enable").ok
    ticks(d, 5)
    d.start_loop()
    plan = d.planner.plan_target
    slow_s = margin_s + 0.004
    posted: list[float] = []

    def slow_plan(req, t_apply_s, serial):
        pm = plan(req, t_apply_s, serial)
        time.sleep(slow_s)  # the plan is posted 4 ms after its start time
        posted.append(time.monotonic())
        return pm

    try:
        assert d.submit_target(TargetRequest("on-time", {"x": 0.16})).accepted
        d.planner.plan_target = slow_plan
        assert d.submit_target(TargetRequest("late", {"x": 0.17})).accepted
    finally:
        d.close()
    events = []
    while not d.outbox.empty():  # no supervisor in this rig: the events wait in the outbox
        ev = d.outbox.get_nowait()
        if ev.kind == "accepted":
            events.append(ev)
    assert {e.target_id for e in events} == {"on-time", "late"}
    by_id = {e.target_id: e.data for e in events}
    late = by_id["late"]
    # no tick can have applied it before it was posted (the tick takes a move half a period early)
    assert late["t_apply_mono_s"] >= posted[0] - 0.5 * cfg.sample_period_s, (late, posted)
    assert late["late_ms"] >= 3.0, late
    assert late["t_apply_mono_s"] - late["t_plan_mono_s"] >= slow_s - 1e-4, late
    on_time = by_id["on-time"]
    # the first tick at or after the planned start (the tick takes a move half a period early)
    assert on_time["t_apply_mono_s"] - on_time["t_plan_mono_s"] >= margin_s - 0.5 * cfg.sample_period_s - 1e-6
