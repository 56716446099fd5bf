"""The planning limits leave the valve current to spare, on every plant the law is certified for.

A move planned at the configured speed and acceleration needs a feed-forward current of about
v/K_v plus the friction and load terms; what is left up to the rated current is all the feedback
has. If the plan itself takes the valve to its limit, the loop is open for as long as it lasts:
the following error grows and the saturation check faults the axis (``valve_saturated``). On the
low-supply variant (-20 %, flow gain down by sqrt(0.8)) a full-stroke move at the 0.25 m/s limit
did exactly that, and the nominal plant peaked at 95 % of the rated current.

Each variant gets a full-stroke move out and back at the config's own limits (lockstep, embedded
plant, gains and the controller's model unchanged), and must make both without a fault, the peak
current at most 90 % of rated. (That every variant then settles in position is a property of the
law at rest, not of the plan: tests/daemon/control/.)
"""

from __future__ import annotations

import numpy as np
import pytest

import hal
from daemon.config import load_config
from daemon.control.certificate import plant_params_for
from daemon.runtime.daemon import Daemon
from daemon.runtime.events import TickEvent
from daemon.runtime.script import ScriptRunner, load_script
from daemon.systemd.logging import get_logger
from plant_emulator.variants import robustness_variants

pytestmark = pytest.mark.timeout(120)

CFG = load_config()
VARIANTS = robustness_variants(plant_params_for(CFG))
HEADROOM_FRACTION = 0.90  # the plan may use at most this share of the rated current; the rest is feedback's
QUINTIC_PEAK_SPEED_RATIO = 1.875  # a quintic move's peak speed over its mean: T = 1.875 * distance / v_max
SETTLE_S = 0.4


def _script(tmp_path, lo_m: float, hi_m: float, t_out: float, t_back: float):
    p = tmp_path / "stroke.toml"
    p.write_text('[[step]]\nt_s = 0.01\ncmd = "enable"\n'
                 f'[[step]]\nt_s = {t_out}\ncmd = "move"\nid = "out"\npositions_m = {{ x = {hi_m}, y = {hi_m} }}\n'
                 f'[[step]]\nt_s = {t_back}\ncmd = "move"\nid = "back"\npositions_m = {{ x = {lo_m}, y = {lo_m} }}\n')
    return load_script(p)


@pytest.mark.parametrize("variant", VARIANTS, ids=[v.name for v in VARIANTS])
def test_a_full_stroke_move_at_the_planning_limits_leaves_current_to_spare(variant, tmp_path):
    lim = CFG.axes["x"].limits
    margin_m = CFG.targets.soft_limit_margin_m + 0.005
    lo_m, hi_m = lim.soft_min_m + margin_m, lim.soft_max_m - margin_m
    backend = hal.create("embedded", list(CFG.axes), {"plant_set": list(variant.plant_set)}, CFG.sample_period_s)
    d = Daemon(CFG, backend)
    d.open()
    # Out from the middle, back over the whole stroke, each move given its planned time and a settle.
    v_max = lim.velocity_m_per_s
    t_out = 0.05
    t_back = t_out + QUINTIC_PEAK_SPEED_RATIO * (hi_m - 0.5 * (lo_m + hi_m)) / v_max + SETTLE_S
    t_end = t_back + QUINTIC_PEAK_SPEED_RATIO * (hi_m - lo_m) / v_max + SETTLE_S
    runner = ScriptRunner(_script(tmp_path, lo_m, hi_m, t_out, t_back), d, get_logger("test"))
    try:
        runner.arm()
        runner.start()
        d.start_loop(until_s=t_end)
        d._thread.join(60)
        rows, _, lost = d.loop.telemetry.read(0)
        recs, _, _ = d.loop.events.drain(0)
    finally:
        runner.close()
        d.close()
    assert lost == 0 and all(r["ok"] for r in runner.results), runner.results
    faults = [r for r in recs if r[0] == TickEvent.FAULT]
    assert not faults, f"{variant.name}: faults {faults}"
    cols = d.loop.telemetry.columns
    for axis, cfg_axis in CFG.axes.items():
        rated_A = cfg_axis.valve.rated_current_mA * 1e-3
        peak_A = float(np.max(np.abs(rows[:, cols.index(f"{axis}.current_A")])))
        travel_m = float(np.ptp(rows[:, cols.index(f"{axis}.position_m")]))
        assert travel_m > 0.9 * (hi_m - lo_m)  # it did make the full stroke
        assert peak_A <= HEADROOM_FRACTION * rated_A, (
            f"{variant.name} ({variant.source}): axis {axis} peaked at {peak_A * 1e3:.1f} mA, "
            f"{peak_A / rated_A:.0%} of rated, on a move planned at {cfg_axis.limits.velocity_m_per_s} m/s")
        final_m = rows[-1, cols.index(f"{axis}.desired_position_m")] - rows[-1, cols.index(f"{axis}.position_m")]
        assert abs(final_m) < 0.001, f"{variant.name}: axis {axis} ended {final_m * 1e3:.3f} mm short"
