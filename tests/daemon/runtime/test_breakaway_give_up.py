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


def test_a_frozen_sensor_under_the_breakaway_ramp_faults_and_the_rod_stops_short():
    cfg = load_config()
    d, b = enabled(cfg, 300)
    try:
        loop = d.loop
        x0_true = b.inner.plants[0].position_m
        frozen = {"x": None}

        def freeze(samples):
            if frozen["x"] is None:
                frozen["x"] = samples[0].position_m
            samples[0].position_m = frozen["x"]

        b.on_read = freeze
        ticks(d, 5)
        target = frozen["x"] + 3.0e-4
        pm = d.planner.plan_target(TargetRequest("creep", {"x": target}), loop.t_s + 0.002, 1)
        assert isinstance(pm, ApplyMove), pm
        loop.post(pm)
        slot = loop.slots[0]
        t_end = None
        for _ in range(3000):  # 3 s at most
            ticks(d, 1)
            if t_end is None and loop.t_s >= slot.ctrl.trajectory.t_end_s:
                t_end = loop.t_s
            if slot.state == AxisState.FAULT:
                break
        assert slot.state == AxisState.FAULT, (
            f"no fault in 3 s; the true rod moved {(b.inner.plants[0].position_m - x0_true) * 1e3:.1f} mm "
            f"with the sensor frozen")
        assert slot.fault_code == FaultCode.POSITION_MOTION_MISMATCH and slot.fault_a == F.MISMATCH_RAMP_NO_MOTION
        assert t_end is not None and loop.t_s - t_end <= 0.5  # the ramp's climb, then give_up_s (0.2 s)
        travel_m = abs(b.inner.plants[0].position_m - x0_true)
        print(f"\nfrozen sensor under the breakaway ramp: fault {(loop.t_s - t_end) * 1e3:.0f} ms after the "
              f"reference ended, true-rod travel {travel_m * 1e3:.2f} mm")
        assert travel_m <= F.MOTION_MISMATCH_TRAVEL_BOUND_M
    finally:
        d.close()
