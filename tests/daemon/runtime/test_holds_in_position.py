"""Every robustness variant comes to rest in position after moves of several sizes, both ways, and holds.

The defect (issue 14): on the variants where the breakaway current is above i_th (new seals, friction
x2; oil at 60 C, the pressure gain down 2.2 x) K1 e + i_th stopped 175-300 um short of the target,
for ever: no IN_POSITION, the target never completed. The breakaway ramp
(daemon/control/stick_recovery.py) frees the rod. What must hold on every variant, both axes
(lockstep, embedded plant, gains and the controller's model nominal):

- each move (half stroke out and full stroke back on x; 20 mm out, 2 mm back, 18 mm back on y;
  2 mm out on x) ends with the axis's IN_POSITION event, no fault;
- for 1 s after it the rod stays inside the in-position tolerance, over the last 0.5 s with at most
  2 sensor counts peak to peak (no stick-slip hunting: a one-count dither is the sensor's
  quantization);
- the rod gets there in at most ``MAX_STEPS`` one-count steps (it frees itself a count at a time);
- at rest the current never passes 0.9 of the frozen-sensor check's motion threshold.
"""

from __future__ import annotations

import numpy as np
import pytest

from daemon.config import load_config
from daemon.control.certificate import plant_params_for
from daemon.experiments.stroke import run_moves, settle_moves
from daemon.runtime.events import TickEvent
from plant_emulator.variants import robustness_variants

pytestmark = pytest.mark.timeout(120)

CFG = load_config()
VARIANTS = robustness_variants(plant_params_for(CFG))
HOLD_AFTER_S = 1.0  # the rod must stay in position this long after IN_POSITION
# The longest measured time to in-position is 0.66 s (oil_60C, y, the 18 mm move back). The plant redraws
# its static friction (4 % 1-sigma) at every reversal, and a +2-3 sigma draw puts the hot oil's retracting
# breakaway (4.46 mA nominal) at the ramp's 4.95 mA cap: the rod then frees itself a count per ~50 ms.
# Which draw a stop gets depends on every reversal before it (the rest guard's probe twitch is one).
SETTLE_S = 0.8
MAX_HOLD_PP_COUNTS = 2
MAX_STEPS = 25  # one-count steps from the end of the reference to IN_POSITION (measured <= 15)


@pytest.mark.parametrize("variant", VARIANTS, ids=[v.name for v in VARIANTS])
def test_every_variant_comes_to_rest_in_position_and_holds(variant):
    mid_m, mv_list = settle_moves(CFG)
    run = run_moves(CFG, variant.plant_set, mv_list, {"x": mid_m, "y": mid_m}, SETTLE_S + HOLD_AFTER_S)
    assert run.lost == 0 and run.script_ok
    assert not run.of_kind(TickEvent.FAULT), f"{variant.name}: faulted"
    t, starts, recs = run.col("t_s"), run.starts_s, run.events
    tol_m = CFG.targets.in_position_tolerance_m
    for ai, (axis, cfg_axis) in enumerate(CFG.axes.items()):
        q_m = run.resolution_m[axis]
        x = run.col(f"{axis}.position_m")
        v_d = run.col(f"{axis}.desired_velocity_m_per_s")
        i_A = run.col(f"{axis}.current_A")
        cap_A = 0.9 * cfg_axis.safety.motion_current_mA * 1e-3
        for k, mv in enumerate(mv_list):
            where = f"{variant.name}: axis {axis}, move {k} to {mv[axis]:.4f} m"
            window = np.nonzero((t >= starts[k]) & (t < starts[k + 1]))[0]
            inpos = [r for r in recs if r[0] == TickEvent.AXIS_IN_POSITION and r[2] == ai
                     and starts[k] <= r[1] < starts[k + 1]]
            assert inpos, f"{where}: never in position, {abs(mv[axis] - x[window[-1]]) * 1e6:.0f} um short"
            k_in = int(np.searchsorted(t, inpos[0][1]))
            k_out = int(np.searchsorted(t, inpos[0][1] + HOLD_AFTER_S))
            assert k_out <= window[-1], f"{where}: in position too late to watch the hold"
            hold = x[k_in:k_out + 1]
            assert np.max(np.abs(hold - mv[axis])) <= tol_m + 1e-9, f"{where}: left the tolerance while holding"
            # The settle may still ring a count or two when the in-position band is first held; the
            # second half of the hold is the rest the rod keeps.
            pp_counts = float(np.ptp(hold[len(hold) // 2:])) / q_m
            assert pp_counts <= MAX_HOLD_PP_COUNTS + 1e-6, f"{where}: hunts, {pp_counts:.0f} counts p-p at rest"
            moving = window[np.abs(v_d[window]) > 0.0]
            k_end = int(moving[-1]) + 1 if moving.size else int(window[0])
            steps = int(np.count_nonzero(np.diff(np.round(x[k_end:k_in + 1] / q_m))))
            assert steps <= MAX_STEPS, f"{where}: {steps} stick-slip steps to in position"
            peak_rest_A = float(np.max(np.abs(i_A[k_end:window[-1]])))
            assert peak_rest_A <= cap_A + 1e-9, f"{where}: {peak_rest_A * 1e3:.2f} mA at rest"
