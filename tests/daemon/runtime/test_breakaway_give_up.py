"""A frozen position sensor at rest must not let the breakaway ramp hold the valve open unseen.

The ramp (daemon/control/stick_recovery.py) adds current while the rod reads still and short of its
target. With the sensor frozen the rod reads still whatever it does, so the ramp climbs to its limit
(4.95 mA in all) and holds it: on the nominal plant, whose rod breaks away at ~2 mA, the true rod
then runs at centimetres a second, below the 5.5 mA from which the frozen-sensor check counts flow
(daemon/runtime/safety.py). The ramp gives up after ``breakaway_give_up_s`` at its limit and the
supervision faults the axis (``position_motion_mismatch``, its ramp sub-reason), safe output.

Lockstep, embedded plant: both axes hold; the x sensor freezes; a target 0.3 mm away (K1 e + i_th
= 4.5 mA, under the frozen-sensor check's 5.5 mA) is accepted and its reference ends.
"""

from __future__ import annotations

import pytest

from daemon.config import load_config
from daemon.runtime import faults as F
from daemon.runtime.api import TargetRequest
from daemon.runtime.faults import FaultCode
from daemon.runtime.mailbox import ApplyMove
from daemon.runtime.states import AxisState
from tests.daemon.runtime.test_runtime_loop import enabled, ticks

pytestmark = pytest.mark.timeout(120)


def _frozen_and_short(offset_m: float, seconds: float = 3.0):
    """Both axes hold; the x sensor freezes; a target ``offset_m`` away is applied and ticked for up to
    ``seconds``. Returns (daemon, backend, slot, true rod travel in m, time from the reference's end to
    the fault or None)."""
    cfg = load_config()
    d, b = enabled(cfg, 300)
    loop = d.loop
    x0_true = b.inner.plants[0].position_m
    frozen = {"x": None}

    def freeze(samples):
        if frozen["x"] is None:
            frozen["x"] = samples[0].position_m
        samples[0].position_m = frozen["x"]

    b.on_read = freeze
    ticks(d, 5)
    pm = d.planner.plan_target(TargetRequest("creep", {"x": frozen["x"] + offset_m}), loop.t_s + 0.002, 1)
    assert isinstance(pm, ApplyMove), pm
    loop.post(pm)
    slot = loop.slots[0]
    t_end = None
    for _ in range(int(seconds / cfg.sample_period_s)):
        ticks(d, 1)
        if t_end is None and loop.t_s >= slot.ctrl.trajectory.t_end_s:
            t_end = loop.t_s
        if slot.state == AxisState.FAULT:
            break
    travel_m = abs(b.inner.plants[0].position_m - x0_true)
    return d, slot, travel_m, (loop.t_s - t_end) if slot.state == AxisState.FAULT and t_end is not None else None


def test_a_frozen_sensor_under_the_breakaway_ramp_faults_and_the_rod_stops_short():
    """0.3 mm short: K1 e + i_th = 4.5 mA, under 5.5 mA; the ramp climbs to its limit and gives up."""
    d, slot, travel_m, after_s = _frozen_and_short(3.0e-4)
    try:
        assert slot.state == AxisState.FAULT, f"no fault in 3 s; the true rod moved {travel_m * 1e3:.1f} mm"
        assert slot.fault_code == FaultCode.POSITION_MOTION_MISMATCH and slot.fault_a == F.MISMATCH_RAMP_NO_MOTION
        assert after_s is not None and after_s <= 0.5  # the ramp's climb, then give_up_s (0.2 s)
        print(f"\nfrozen sensor under the breakaway ramp: fault {after_s * 1e3:.0f} ms after the reference "
              f"ended, true-rod travel {travel_m * 1e3:.2f} mm")
        assert travel_m <= F.MOTION_MISMATCH_TRAVEL_BOUND_M
    finally:
        d.close()


@pytest.mark.xfail(strict=True, reason="OPEN safety defect (docs/service.md, position_motion_mismatch): a sensor "
                   "frozen 2-3 counts short leaves the at-rest push on and the rod creeps unseen until the end stop")
@pytest.mark.parametrize("offset_m", [6.0e-5, -6.0e-5])
def test_a_frozen_sensor_a_few_counts_short_does_not_leave_the_push_driving_the_rod(offset_m):
    """2-3 counts short, inside the ramp's engage distance: the push i_th + K1 e (2.4-2.7 mA) is on, which
    moves the nominal rod (breakaway ~2 mA) under the frozen-sensor check's 5.5 mA: it creeps 3.6-5.5
    mm/s (lockstep), unseen until the end-stop pattern at the stop. A latch of the push once the rod has read
    still for 0.1 s stopped it (0.4-0.7 mm), but made the seals_new variant's lap-free hold hunt by 4
    counts, so it is not shipped; this test says the hole is open until a fix passes both."""
    d, slot, travel_m, _ = _frozen_and_short(offset_m)
    try:
        print(f"\nfrozen sensor {offset_m * 1e6:+.0f} um short: true-rod travel {travel_m * 1e3:.2f} mm in 3 s, "
              f"state {AxisState(slot.state).name}")
        assert travel_m <= 1.0e-3
    finally:
        d.close()
