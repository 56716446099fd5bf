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


def _frozen_and_short(offset_m: float, seconds: float = 3.0, axis: int = 0, plant_set: tuple[str, ...] = (),
                      overrides: tuple[str, ...] = ()) -> tuple:
    """Both axes hold; axis ``axis``'s sensor freezes; a target ``offset_m`` away is applied and ticked for
    up to ``seconds``. Returns (daemon, slot, true rod travel in m, time from the reference's end to the
    fault or None, the largest |current| commanded from ``rest_verify_s`` + 5 ms after the reference's end,
    the true rod's travel over the last second)."""
    cfg = load_config(overrides=list(overrides))
    d, b = enabled(cfg, 300, plant_set=list(plant_set))
    loop = d.loop
    name = d.axes[axis]
    x0_true = b.inner.plants[axis].position_m
    frozen: dict[str, float | None] = {"x": None}

    def freeze(samples):
        if frozen["x"] is None:
            frozen["x"] = samples[axis].position_m
        samples[axis].position_m = frozen["x"]

    b.on_read = freeze
    ticks(d, 5)
    pm = d.planner.plan_target(TargetRequest("creep", {name: frozen["x"] + offset_m}), loop.t_s + 0.002, 1)
    assert isinstance(pm, ApplyMove), pm
    loop.post(pm)
    slot = loop.slots[axis]
    t_end = None
    late_peak_A = 0.0
    settle_s = cfg.axes[name].controller.rest_verify_s + 0.005
    n = int(seconds / cfg.sample_period_s)
    x_late = x0_true
    for k in range(n):
        if k == n - int(1.0 / cfg.sample_period_s):
            x_late = b.inner.plants[axis].position_m
        ticks(d, 1)
        if t_end is None and loop.t_s >= slot.ctrl.trajectory.t_end_s:
            t_end = loop.t_s
        if t_end is not None and loop.t_s >= t_end + settle_s:
            late_peak_A = max(late_peak_A, abs(slot.ctrl.current_A))
        if slot.state == AxisState.FAULT:
            break
    travel_m = abs(b.inner.plants[axis].position_m - x0_true)
    after_s = (loop.t_s - t_end) if slot.state == AxisState.FAULT and t_end is not None else None
    return d, slot, travel_m, after_s, late_peak_A, abs(b.inner.plants[axis].position_m - x_late)


def test_a_frozen_sensor_under_the_breakaway_ramp_faults_and_the_rod_stops_short():
    """0.3 mm short: K1 e + i_th = 4.5 mA, under 5.5 mA; the ramp climbs to its limit and gives up."""
    d, slot, travel_m, after_s, _, _ = _frozen_and_short(3.0e-4)
    try:
        assert slot.state == AxisState.FAULT, f"no fault in 3 s; the true rod moved {travel_m * 1e3:.1f} mm"
        assert slot.fault_code == FaultCode.POSITION_MOTION_MISMATCH and slot.fault_a == F.MISMATCH_RAMP_NO_MOTION
        assert after_s is not None and after_s <= 0.5  # the ramp's climb, then give_up_s (0.2 s)
        print(f"\nfrozen sensor under the breakaway ramp: fault {after_s * 1e3:.0f} ms after the reference "
              f"ended, true-rod travel {travel_m * 1e3:.2f} mm")
        assert travel_m <= F.MOTION_MISMATCH_TRAVEL_BOUND_M
    finally:
        d.close()


#: How far the true rod may creep with its sensor frozen within the breakaway ramp's engage distance:
#: the rest push (up to ~2.7 mA) acts for ``rest_verify_s`` (50 ms) before the probe clamps it to
#: 0.5 mA, below every certified machine's breakaway. Measured at most REST_CREEP_MEASURED_M.
REST_CREEP_BOUND_M = 1.0e-3
CREEP_CASES = [("nominal", 0, 6.0e-5), ("nominal", 0, -6.0e-5), ("nominal", 1, 7.0e-5), ("nominal", 1, -4.0e-5),
               ("oil_20C", 0, 6.0e-5), ("oil_20C", 1, -6.0e-5), ("seals_new", 0, 7.0e-5), ("oil_60C", 1, -7.0e-5)]


def _variant(name: str) -> tuple[str, ...]:
    from daemon.control.certificate import plant_params_for
    from plant_emulator.variants import robustness_variants

    return next(v.plant_set for v in robustness_variants(plant_params_for(load_config())) if v.name == name)


@pytest.mark.parametrize("variant,axis,offset_m", CREEP_CASES,
                         ids=[f"{v}-{'xy'[a]}-{o * 1e6:+.0f}um" for v, a, o in CREEP_CASES])
def test_a_frozen_sensor_a_few_counts_short_does_not_leave_the_push_driving_the_rod(variant, axis, offset_m):
    """1-3 counts short, inside the ramp's engage distance: the push i_th + K1 e (2.2-2.7 mA) is on and
    moves a free rod (nominal breakaway ~2 mA, cold oil 0.8 mA) under the frozen-sensor check's 5.5 mA.
    The rest guard (daemon/control/rest_guard.py) probes after 50 ms with the reading unchanged: 0.5 mA,
    and no answer from the frozen sensor, so it stays there. The rod stops within the bound, no fault
    (the daemon cannot tell a frozen sensor from a rod that did not spring back; the next move can)."""
    d, slot, travel_m, _, late_peak_A, last_s_m = _frozen_and_short(offset_m, 2.0, axis, _variant(variant))
    try:
        probe_A = d.cfg.axes[slot.name].controller.rest_probe_current_mA * 1e-3
        print(f"\nfrozen sensor {offset_m * 1e6:+.0f} um short ({variant}, {slot.name}): true-rod travel "
              f"{travel_m * 1e3:.2f} mm in 2 s, current after the probe {late_peak_A * 1e3:.2f} mA, "
              f"state {AxisState(slot.state).name}")
        assert late_peak_A <= probe_A + 1e-12, "the push is still on after the probe"
        assert d.status()["axes"][slot.name]["rest_probe"] is True  # what a technician sees
        assert travel_m <= REST_CREEP_BOUND_M
        assert last_s_m <= 2.0e-5, f"still creeping: {last_s_m * 1e6:.0f} um in the last second"
        assert slot.state != AxisState.FAULT
    finally:
        d.close()


#: With the ramp off the push can be anything up to the frozen-sensor check's 5.5 mA (0.42 mm short):
#: at ~28 mm/s (nominal) to ~38 mm/s (cold oil) for rest_verify_s, plus the move to the frozen target.
#: Measured at most 1.87 mm (cold oil, 0.4 mm short).
REST_CREEP_RAMP_OFF_BOUND_M = 3.0e-3
RAMP_OFF_CASES = [("nominal", 1.25e-4), ("nominal", -2.5e-4), ("nominal", 3.5e-4), ("oil_20C", 4.0e-4)]


@pytest.mark.parametrize("variant,offset_m", RAMP_OFF_CASES, ids=[f"{v}-{o * 1e6:+.0f}um" for v, o in RAMP_OFF_CASES])
def test_with_the_ramp_off_a_frozen_sensor_beyond_its_engage_distance_is_probed_too(variant, offset_m):
    """The hardware example runs without the breakaway ramp, so nothing gives up beyond 3 counts: a
    frozen sensor 5-16 counts short left i_th + K1 e (3.1-5.4 mA, under the frozen-sensor check's
    5.5 mA) driving the rod unseen. With the ramp off the guard covers every error at rest."""
    d, slot, travel_m, _, late_peak_A, last_s_m = _frozen_and_short(
        offset_m, 2.0, plant_set=_variant(variant), overrides=("axis_defaults.controller.breakaway_ramp_mA_per_s=0",))
    try:
        print(f"\nramp off, frozen {offset_m * 1e6:+.0f} um short ({variant}): true-rod travel {travel_m * 1e3:.2f} mm "
              f"in 2 s, current after the probe {late_peak_A * 1e3:.2f} mA, state {AxisState(slot.state).name}")
        assert late_peak_A == 0.0 and last_s_m <= 2.0e-5
        assert travel_m <= REST_CREEP_RAMP_OFF_BOUND_M
    finally:
        d.close()


def test_without_the_rest_guard_the_push_drives_the_rod_unseen():
    """The defect the guard closes, shown (so the test above can fail): with ``rest_verify_s = 0`` the
    push stays on and the nominal rod creeps millimetres in 2 s with the daemon reading it still."""
    d, slot, travel_m, _, late_peak_A, _ = _frozen_and_short(6.0e-5, 2.0,
                                                          overrides=("axis_defaults.controller.rest_verify_s=0",))
    try:
        print(f"\nno rest guard: true-rod travel {travel_m * 1e3:.2f} mm in 2 s at {late_peak_A * 1e3:.2f} mA")
        assert slot.state != AxisState.FAULT and late_peak_A > 2.0e-3 and travel_m > 3.0 * REST_CREEP_BOUND_M
    finally:
        d.close()


def test_a_sensor_that_freezes_after_the_probe_proved_a_stuck_rod_is_probed_again_and_left_at_the_null():
    """New seals: the rod sticks 2-3 counts short with the push on; the probe's answer (the rod springs
    back a count) proves it stuck at that current, and the push returns. If the sensor then freezes, the
    push would stay on for ever: within the ramp's engage distance the guard probes again after
    ``rest_reverify_s`` with the reading unchanged, gets no answer, and holds the valve at its null;
    just past it, the breakaway ramp climbs and gives up (a fault). Either way within reverify_s."""
    cfg = load_config()
    d, b = enabled(cfg, 300, plant_set=list(_variant("seals_new")))
    try:
        loop, slot = d.loop, d.loop.slots[0]
        guard = slot.ctrl.guard
        for k, step_m in enumerate((2.0e-3, -5.0e-3, 8.0e-3, -3.0e-3, 6.0e-3, -9.0e-3)):  # until one stops short
            pm = d.planner.plan_target(TargetRequest(f"stick{k}", {"x": slot.ctrl.position_m + step_m}),
                                       loop.t_s + 0.002, k + 1)
            assert isinstance(pm, ApplyMove), pm
            loop.post(pm)
            for _ in range(1500):
                ticks(d, 1)
                if guard.proven_A > 1.0e-3:
                    break
            if guard.proven_A > 1.0e-3:
                break
        assert guard.proven_A > 1.0e-3, "the new seals' rod never stuck short with the push on"
        frozen = slot.ctrl.position_m

        def freeze(samples):
            samples[0].position_m = frozen

        b.on_read = freeze
        t_freeze, x_true = loop.t_s, b.inner.plants[0].position_m
        t_safe = None  # the valve at its null (a probe without an answer) or the axis faulted
        for _ in range(3000):
            ticks(d, 1)
            if slot.state == AxisState.FAULT:
                t_safe = t_safe or loop.t_s
                break
            if t_safe is None and slot.ctrl.current_A == 0.0 and guard.probing:
                t_safe = loop.t_s
            if t_safe is not None:
                assert slot.ctrl.current_A == 0.0, "the probe let go without an answer"
        travel_m = abs(b.inner.plants[0].position_m - x_true)
        how = (f"fault {F.fault_message(slot.fault_code, slot.fault_a, slot.fault_b, slot.fault_detail)}"
               if slot.state == AxisState.FAULT else "at the null")
        print(f"\nfroze {slot.ctrl.error_m * 1e6:+.0f} um short after a proof at {guard.proven_A * 1e3:.2f} mA: "
              f"safe {(t_safe - t_freeze) * 1e3:.0f} ms later ({how}), true-rod travel {travel_m * 1e6:.0f} um"
              if t_safe is not None else "\nnever safe")
        ctl = cfg.axes["x"].controller
        assert t_safe is not None and t_safe - t_freeze <= ctl.rest_reverify_s + 0.05
        if slot.state == AxisState.FAULT:
            # Frozen just past the ramp's engage distance: the ramp climbed (4.95 mA moves the new seals'
            # rod) and gave up, within the ramp's own bound.
            assert slot.fault_code == FaultCode.POSITION_MOTION_MISMATCH and slot.fault_a == F.MISMATCH_RAMP_NO_MOTION
            assert travel_m <= F.MOTION_MISMATCH_TRAVEL_BOUND_M
        else:
            assert travel_m <= REST_CREEP_BOUND_M
    finally:
        d.close()
