"""The rest guard (daemon/control/rest_guard.py) on its own: when it probes, what an answer proves,
that it probes again, and where it stays out of the way."""

from __future__ import annotations

import pytest

from daemon.config import load_config
from daemon.control.axis import rest_guard, stick_recovery
from daemon.control.rest_guard import RestGuard
from tests.support.config_refusal import assert_refused

DT = 1e-3
Q = 25e-6
PUSH_A = 2.5e-3


def _guard() -> RestGuard:
    cfg = load_config()
    return rest_guard(cfg.axes["x"], cfg.targets.in_position_tolerance_m, stick_recovery(cfg.axes["x"], 0.0))


def _run(g: RestGuard, n: int, i_A: float = PUSH_A, e_m: float = 2 * Q, x_m: float = 0.1, at_rest: bool = True):
    return [g.apply(i_A, e_m, x_m, at_rest, DT) for _ in range(n)]


def test_the_shipped_guard_is_on_and_probes_at_the_null():
    g = _guard()
    assert g.verify_s == pytest.approx(0.03) and g.reverify_s == pytest.approx(1.0) and g.probe_A == 0.0


def test_a_push_held_with_the_reading_unchanged_is_probed_after_verify_s_and_stays_clamped_without_an_answer():
    g = _guard()
    n_verify = round(g.verify_s / DT)
    out = _run(g, n_verify - 1)
    assert out == [PUSH_A] * (n_verify - 1)  # the push acts while it may still move the rod a count
    out = _run(g, 5000)  # a frozen reading never answers
    assert set(out) == {0.0} and g.probing
    assert g.apply(-PUSH_A, -2 * Q, 0.1, True, DT) == 0.0  # either sign


def test_an_answer_proves_the_level_the_rod_held_and_it_is_probed_again_only_after_reverify_s():
    g = _guard()
    _run(g, round(g.verify_s / DT))
    assert g.probing
    # The stuck rod springs back a count when the push is dropped: the sensor is alive.
    assert g.apply(PUSH_A, 2 * Q, 0.1 - Q, True, DT) == PUSH_A
    assert not g.probing and g.proven_A == pytest.approx(PUSH_A)
    # At the proven level it holds for reverify_s with the reading unchanged (the answer's tick counts),
    # then one more probe.
    n = round(g.reverify_s / DT)
    out = _run(g, n - 2, e_m=2 * Q, x_m=0.1 - Q)
    assert out == [PUSH_A] * (n - 2)
    assert _run(g, 1, e_m=2 * Q, x_m=0.1 - Q) == [0.0] and g.probing
    # A current above the proven level gets the short time again.
    g.apply(PUSH_A, 2 * Q, 0.1, True, DT)  # answered
    out = _run(g, round(g.verify_s / DT), i_A=1.5 * PUSH_A, e_m=2 * Q)
    assert out[-1] == 0.0 and g.probing


def test_a_changing_reading_is_evidence_enough_and_no_probe_is_made():
    g = _guard()
    out = [g.apply(PUSH_A, 2 * Q, 0.1 + (k % 2) * Q, True, DT) for k in range(2000)]
    assert set(out) == {PUSH_A} and not g.probing


def test_it_stays_out_of_moves_the_ramps_domain_and_errors_beyond_the_tolerance():
    g = _guard()
    assert set(_run(g, 500, at_rest=False)) == {PUSH_A}          # a move
    assert set(_run(g, 500, e_m=g.engage_m + Q / 2)) == {PUSH_A}  # the breakaway ramp's (its own give-up)
    assert set(_run(g, 500, i_A=g.probe_A)) == {g.probe_A}        # nothing above the probe's current
    _run(g, round(g.verify_s / DT))
    assert g.probing
    assert g.apply(PUSH_A, g.release_m + Q, 0.1, True, DT) == PUSH_A and not g.probing  # a real error
    g.reset()
    assert g.proven_A < 0.0 and not g.probing and g.still_s == 0.0


def test_with_the_breakaway_ramp_off_it_covers_every_error_at_rest():
    cfg = load_config(overrides=["axis_defaults.controller.breakaway_ramp_mA_per_s=0"])
    g = rest_guard(cfg.axes["x"], cfg.targets.in_position_tolerance_m, stick_recovery(cfg.axes["x"], 0.0))
    assert g.engage_m == float("inf") and g.release_m == float("inf")
    out = _run(g, 100, e_m=0.3e-3)  # 12 counts short: no ramp would give up here
    assert out[-1] == 0.0 and g.probing


def test_off_at_zero():
    g = RestGuard(verify_s=0.0)
    assert set(_run(g, 5000)) == {PUSH_A}


@pytest.mark.parametrize("sets, path", [
    (["axis_defaults.controller.rest_probe_current_mA=1.5"], "axes.x.controller.rest_probe_current_mA"),
    (["axis_defaults.controller.rest_probe_current_mA=-0.1"], "axes.x.controller.rest_probe_current_mA"),
    (["axis_defaults.controller.rest_verify_s=0.002"], "axes.x.controller.rest_verify_s"),
    (["axis_defaults.controller.rest_reverify_s=0"], "axes.x.controller.rest_reverify_s"),
])
def test_a_guard_config_whose_probe_could_move_the_rod_or_comes_too_early_is_refused(sets, path):
    assert_refused(sets, path)


def test_every_reset_of_the_axis_forgets_the_probe():
    cfg = load_config()
    from daemon.control.axis import AxisControl
    from hal import SensorSample

    ax = AxisControl("x", cfg.axes["x"], DT, in_position_tolerance_m=cfg.targets.in_position_tolerance_m)
    s = SensorSample(axis="x", seq=0, t_s=0.0, position_m=0.15)
    ax.start(s, 0.0)
    for reset in (lambda: ax.start(s, 0.0), lambda: ax.move_to(0.16, 0.0), lambda: ax.follow(ax.plan(0.15, 0.0)),
                  lambda: ax.select(ax.kind)):
        ax.guard.probing, ax.guard.proven_A, ax.guard.still_s = True, 2e-3, 0.5
        reset()
        assert not ax.guard.probing and ax.guard.proven_A < 0.0 and ax.guard.still_s == 0.0
