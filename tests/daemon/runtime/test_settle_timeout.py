"""A target an axis cannot reach is aborted ``not_settled`` after ``targets.in_position_timeout_s``.

Before, a rod stuck short beyond the in-position tolerance (a machine stickier than the breakaway ramp
frees, or the ramp off, as on the hardware example) left its target open for ever: no in_position, no
aborted, and the vision computer waiting. Lockstep, embedded plant with a breakaway of 2000 N (~11 mA)
and the ramp off: the rod sticks ~0.6 mm short of a 1 mm move.
"""

from __future__ import annotations

import pytest

from daemon.config import load_config
from daemon.runtime.api import TargetRequest
from daemon.runtime.events import AbortReason, TickEvent
from daemon.runtime.mailbox import ApplyMove
from daemon.runtime.states import AxisState
from tests.daemon.runtime.test_runtime_loop import enabled, ticks

pytestmark = pytest.mark.timeout(120)

STICKY = ["friction.static_N=2000.0", "friction.coulomb_N=300.0"]  # breakaway ~11 mA


def _events(loop, kind):
    ev = loop.events
    return [(ev.t_s[i], ev.axis[i], ev.code[i], ev.serial[i], ev.a[i])
            for i in range(ev.written) if ev.kind[i] == int(kind)]


@pytest.mark.parametrize("timeout_s", [0.5, 0.0])
def test_an_axis_stuck_short_of_its_target_aborts_it_not_settled_and_holds_on(timeout_s):
    cfg = load_config(overrides=["axis_defaults.controller.breakaway_ramp_mA_per_s=0",
                                 f"targets.in_position_timeout_s={timeout_s!r}"])
    d, b = enabled(cfg, 300, plant_set=STICKY)
    try:
        loop, slot = d.loop, d.loop.slots[0]
        target_m = slot.ctrl.position_m + 1.0e-3
        pm = d.planner.plan_target(TargetRequest("stuck", {"x": target_m}), loop.t_s + 0.002, 7)
        assert isinstance(pm, ApplyMove), pm
        loop.post(pm)
        ticks(d, 1)
        t_end = slot.ctrl.trajectory.t_end_s
        ticks(d, int((0.5 + 1.0) / cfg.sample_period_s))
        short_m = target_m - slot.ctrl.position_m
        assert short_m > cfg.targets.in_position_tolerance_m, f"the rod got within {short_m * 1e6:.0f} um"
        assert not _events(loop, TickEvent.AXIS_IN_POSITION) and not _events(loop, TickEvent.IN_POSITION)
        aborted = _events(loop, TickEvent.ABORTED)
        if timeout_s == 0.0:
            assert not aborted and slot.serial == 7  # off: the target stays open, as before
        else:
            assert len(aborted) == 1, aborted
            t_s, axis, code, serial, err_m = aborted[0]
            assert (axis, code, serial) == (0, int(AbortReason.NOT_SETTLED), 7)
            assert t_end + timeout_s <= t_s <= t_end + timeout_s + 0.002
            # the error when it gave up (the rod may move a count after: the rest guard's probe)
            assert -err_m > cfg.targets.in_position_tolerance_m
            print(f"\nnot settled: aborted {(t_s - t_end) * 1e3:.0f} ms after the reference ended, "
                  f"{-err_m * 1e6:.0f} um short")
            assert slot.serial == 0 and loop.active_serial == 0
        assert slot.state == AxisState.ENABLED  # holds on; no fault
    finally:
        d.close()
