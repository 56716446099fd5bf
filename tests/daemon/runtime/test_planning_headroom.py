"""The planning limits leave the valve current to spare, on every plant the law is certified for.

A move planned at the configured speed and acceleration needs a feed-forward current of about
v/K_v plus the friction and load terms; what is left up to the rated current is all the feedback
has. If the plan itself takes the valve to its limit, the loop is open for as long as it lasts:
the following error grows and the saturation check faults the axis (``valve_saturated``). On the
low-supply variant (-20 %, flow gain down by sqrt(0.8)) a full-stroke move at the 0.25 m/s limit
did exactly that, and the nominal plant peaked at 95 % of the rated current.

Each variant gets a full-stroke move out and back at the config's own limits (lockstep, embedded
plant, gains and the controller's model unchanged: daemon/experiments/stroke.py), and must make
both without a fault, the peak current at most 90 % of rated. (That every variant then settles in
position is a property of the law at rest, not of the plan: tests/daemon/control/.)
"""

from __future__ import annotations

import pytest

from daemon.config import load_config
from daemon.control.certificate import plant_params_for
from daemon.experiments.stroke import full_stroke
from plant_emulator.variants import robustness_variants

pytestmark = pytest.mark.timeout(120)

CFG = load_config()
VARIANTS = robustness_variants(plant_params_for(CFG))
HEADROOM_FRACTION = 0.90  # the plan may use at most this share of the rated current; the rest is feedback's


@pytest.mark.parametrize("variant", VARIANTS, ids=[v.name for v in VARIANTS])
def test_a_full_stroke_move_at_the_planning_limits_leaves_current_to_spare(variant):
    run = full_stroke(CFG, variant.plant_set)
    assert run.rows_lost == 0 and run.script_ok
    assert not run.faults, f"{variant.name}: faults {run.faults}"
    for name, a in run.axes.items():
        assert a.travel_m > 0.9 * (run.hi_m - run.lo_m)  # it did make the full stroke
        assert a.peak_fraction <= HEADROOM_FRACTION, (
            f"{variant.name} ({variant.source}): axis {name} peaked at {a.peak_current_A * 1e3:.1f} mA, "
            f"{a.peak_fraction:.0%} of rated, on a move planned at {CFG.axes[name].limits.velocity_m_per_s} m/s")
        assert abs(a.final_error_m) < 0.001, f"{variant.name}: axis {name} ended {a.final_error_m * 1e3:.3f} mm short"
