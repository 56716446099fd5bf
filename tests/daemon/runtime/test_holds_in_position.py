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

import hal
from daemon.config import load_config
from daemon.control.certificate import plant_params_for
from daemon.control.trajectory import rest_to_rest_duration_s
from daemon.runtime.daemon import Daemon
from daemon.runtime.events import TickEvent
from daemon.runtime.script import ScriptRunner, load_script
from daemon.systemd.logging import get_logger
from plant_emulator.variants import robustness_variants

pytestmark = pytest.mark.timeout(120)

CFG = load_config()
VARIANTS = robustness_variants(plant_params_for(CFG))
HOLD_AFTER_S = 1.0  # the rod must stay in position this long after IN_POSITION
SETTLE_S = 0.35  # the longest measured time to in-position is 0.18 s (oil_60C)
MAX_HOLD_PP_COUNTS = 2
MAX_STEPS = 25  # one-count steps from the end of the reference to IN_POSITION (measured <= 15)


def _moves():
    lim = CFG.axes["x"].limits
    margin_m = CFG.targets.soft_limit_margin_m + 0.005
    lo_m, hi_m = lim.soft_min_m + margin_m, lim.soft_max_m - margin_m
    mid_m = 0.5 * (lo_m + hi_m)
    return mid_m, [{"x": hi_m, "y": mid_m + 0.02}, {"x": lo_m, "y": mid_m + 0.018}, {"x": lo_m + 0.002, "y": mid_m}]


@pytest.mark.parametrize("variant", VARIANTS, ids=[v.name for v in VARIANTS])
def test_every_variant_comes_to_rest_in_position_and_holds(variant, tmp_path):
    lim = CFG.axes["x"].limits
    mid_m, moves = _moves()
    text = '[[step]]\nt_s = 0.01\ncmd = "enable"\n'
    t_s, prev, starts = 0.05, {"x": mid_m, "y": mid_m}, []
    for k, mv in enumerate(moves):
        text += f'[[step]]\nt_s = {t_s}\ncmd = "move"\nid = "m{k}"\npositions_m = {{ x = {mv["x"]}, y = {mv["y"]} }}\n'
        starts.append(t_s)
        t_s += max(rest_to_rest_duration_s(abs(mv[a] - prev[a]), lim.velocity_m_per_s, lim.accel_m_per_s2)
                   for a in mv) + SETTLE_S + HOLD_AFTER_S
        prev = mv
    starts.append(t_s)
    path = tmp_path / "moves.toml"
    path.write_text(text)
    backend = hal.create("embedded", list(CFG.axes), {"plant_set": list(variant.plant_set)}, CFG.sample_period_s)
    d = Daemon(CFG, backend)
    d.open()
    runner = ScriptRunner(load_script(path), d, get_logger("test"))
    try:
        runner.arm()
        runner.start()
        d.start_loop(until_s=t_s)
        d._thread.join(60)
        rows, _, lost = d.loop.telemetry.read(0)
        recs, _, _ = d.loop.events.drain(0)
    finally:
        runner.close()
        d.close()
    assert lost == 0 and all(r["ok"] for r in runner.results), runner.results
    assert not [r for r in recs if r[0] == TickEvent.FAULT], f"{variant.name}: faulted"
    cols = d.loop.telemetry.columns
    t = rows[:, cols.index("t_s")]
    tol_m = CFG.targets.in_position_tolerance_m
    for ai, (axis, cfg_axis) in enumerate(CFG.axes.items()):
        q_m = backend.calibration(axis).position_resolution_m
        x = rows[:, cols.index(f"{axis}.position_m")]
        v_d = rows[:, cols.index(f"{axis}.desired_velocity_m_per_s")]
        i_A = rows[:, cols.index(f"{axis}.current_A")]
        cap_A = 0.9 * cfg_axis.safety.motion_current_mA * 1e-3
        for k, mv in enumerate(moves):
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
