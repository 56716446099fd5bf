"""The breakaway ramp (daemon/control/stick_recovery.py), tick by tick: where it acts, how far, when it stops.

The closed-loop property (every variant reaches and holds in position) is
tests/daemon/runtime/test_holds_in_position.py; these pin the gates and the bounds it relies on.
"""

from __future__ import annotations

import pytest

from daemon.config import load_config
from daemon.control.axis import AxisControl
from daemon.control.stick_recovery import StickRecovery
from hal import SensorSample
from tests.support.config_refusal import assert_refused

DT = 1e-3
CFG = load_config()


def _ramp(**kw) -> StickRecovery:
    p = {"rate_A_per_s": 20e-3, "max_A": 2.5e-3, "engage_m": 75e-6, "still_m_per_s": 2e-3, "bleed_s": 0.01,
         "cap_A": 4.95e-3}
    p.update(kw)
    return StickRecovery(**p)


def _run(r: StickRecovery, n: int, i_A: float, e_m: float, at_rest: bool = True, v: float = 0.0) -> float:
    out = i_A
    for _ in range(n):
        out = r.apply(i_A, e_m, at_rest, v, DT)
    return out


def test_stuck_beyond_the_engage_band_it_grows_at_its_rate_on_the_error_sign():
    r = _ramp()
    assert _run(r, 50, 3.0e-3, 200e-6) == pytest.approx(3.0e-3 + 50 * DT * 20e-3)
    r = _ramp()
    assert _run(r, 50, -3.0e-3, -200e-6) == pytest.approx(-3.0e-3 - 50 * DT * 20e-3)


def test_it_is_bounded_by_its_maximum_and_the_total_by_the_cap():
    r = _ramp()
    _run(r, 1000, 0.5e-3, 500e-6)  # a second: 20 mA of ramp asked for
    assert r.extra_A == pytest.approx(2.5e-3)
    r = _ramp()
    out = _run(r, 1000, -3.9e-3, -500e-6)
    assert out == pytest.approx(-4.95e-3) and r.extra_A == pytest.approx(-1.05e-3)
    r = _ramp()
    assert _run(r, 100, 5.2e-3, 500e-6) == 5.2e-3 and r.extra_A == 0.0  # already past the cap: nothing added


def test_it_does_nothing_while_the_reference_moves_or_inside_the_band_or_switched_off():
    r = _ramp()
    assert _run(r, 100, 3e-3, 200e-6, at_rest=False) == 3e-3 and r.extra_A == 0.0
    assert _run(r, 100, 1e-3, 60e-6) == 1e-3 and r.extra_A == 0.0
    off = _ramp(rate_A_per_s=0.0)
    assert _run(off, 100, 3e-3, 200e-6) == 3e-3


def test_a_move_starting_zeroes_it_at_once():
    r = _ramp()
    _run(r, 50, 3e-3, 200e-6)
    assert r.extra_A > 0.9e-3
    assert r.apply(3e-3, 200e-6, False, 0.0, DT) == 3e-3 and r.extra_A == 0.0


def test_it_holds_while_the_rod_moves_and_bleeds_off_inside_the_band():
    r = _ramp()
    _run(r, 50, 3e-3, 200e-6)
    held = r.extra_A
    _run(r, 5, 3e-3, 175e-6, v=-5e-3)  # creeping a count: hold the level that broke it away
    assert r.extra_A == held
    _run(r, 50, 1e-3, 50e-6)  # landed inside the band: five bleed time constants
    assert 0.0 <= r.extra_A < 0.01 * held


def test_an_error_of_the_other_sign_zeroes_it():
    r = _ramp()
    _run(r, 50, 3e-3, 200e-6)
    out = r.apply(-0.5e-3, -50e-6, True, 0.0, DT)  # past the target: never push away from it
    assert out == -0.5e-3 and r.extra_A == 0.0


def _sample(x_m: float, seq: int) -> SensorSample:
    return SensorSample("x", seq=seq, t_s=seq * DT, position_m=x_m, p_head_Pa=3e6, p_rod_Pa=4e6)


def test_the_axis_resets_it_on_enable_new_target_and_law_switch():
    """Enable and fault reset go through ``start``; a new target through ``follow``/``move_to``."""
    ax = AxisControl("x", CFG.axes["x"], DT, in_position_tolerance_m=CFG.targets.in_position_tolerance_m)
    assert ax.stick.rate_A_per_s > 0.0
    assert ax.stick.rate_A_per_s == pytest.approx(CFG.axes["x"].controller.breakaway_ramp_mA_per_s * 1e-3)
    assert ax.stick.cap_A == pytest.approx(0.9 * CFG.axes["x"].safety.motion_current_mA * 1e-3)
    ax.start(_sample(0.15, 0), 0.0)
    x_stuck = 0.15 - 200e-6  # held 0.2 mm short of the hold position by friction
    k = 1
    for _ in range(100):
        ax.step(_sample(x_stuck, k), k * DT)
        k += 1
    assert ax.stick.extra_A > 0.5e-3
    for reset in (lambda: ax.start(_sample(x_stuck, k), k * DT), lambda: ax.move_to(0.16, k * DT),
                  lambda: ax.follow(ax.plan(0.15, k * DT)), lambda: ax.select(ax.kind)):
        ax.stick.extra_A = 1e-3
        reset()
        assert ax.stick.extra_A == 0.0


@pytest.mark.parametrize("sets, path", [
    (["axis_defaults.controller.breakaway_engage_m=1e-4"], "axes.x.controller.breakaway_engage_m"),
    (["axis_defaults.controller.breakaway_max_mA=20"], "axes.x.controller.breakaway_max_mA"),
    (["axis_defaults.controller.breakaway_ramp_mA_per_s=-1"], "axes.x.controller.breakaway_ramp_mA_per_s"),
    (["axis_defaults.controller.breakaway_bleed_s=0"], "axes.x.controller.breakaway_bleed_s"),
])
def test_a_ramp_config_that_could_not_land_in_position_or_is_no_correction_is_refused(sets, path):
    assert_refused(sets, path)
