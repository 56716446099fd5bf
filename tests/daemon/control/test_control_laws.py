"""Control laws (eqs. 24, 34-36), gain design (eqs. 25-31) and the metric (eq. 33), worked by hand."""

import math

import numpy as np
import pytest

from daemon.config import DaemonConfig
from daemon.control.controllers import ControlGains, ControllerKind, TrackingController
from daemon.control.gains import closed_loop_poles, control_gains, design, observer_params
from daemon.control.metrics import lag_compensated_rms, tracking_metrics


def gains(kind=ControllerKind.AFC, k3=1e-3, ith=1e-3, band=1e-4, lim=0.035):
    return ControlGains(kind, 10.0, 0.14, k3 if kind is ControllerKind.AFC else 0.0, ith, band, lim)


def test_acceleration_feedback_law_worked_values():
    c = TrackingController(gains())
    i = c.compute(x_d=0.1005, v_d=0.2, a_d=1.0, x=0.1, v_hat=0.15, acc_hat=3.0)
    # K1*e = 10*5e-4 = 5 mA; K2*(v_d-v) = 0.14*0.05 = 7 mA; K3*(a_d-a) = 1e-3*(-2) = -2 mA;
    # i_c = i_th * clamp(e/band) = 1 mA * clamp(5) = 1 mA.
    assert c.position_term_A == pytest.approx(5e-3)
    assert c.velocity_term_A == pytest.approx(7e-3)
    assert c.accel_term_A == pytest.approx(-2e-3)
    assert c.deadband_term_A == pytest.approx(1e-3)
    assert i == pytest.approx(11e-3) and not c.saturated


def test_pd_ignores_acceleration_and_deadband_ramps_inside_band():
    c = TrackingController(gains(ControllerKind.PD))
    i = c.compute(x_d=0.10005, v_d=0.0, a_d=50.0, x=0.1, v_hat=0.0, acc_hat=-50.0)
    # e = 5e-5 = band/2 -> i_c = i_th/2; no K3 term in eq. 35.
    assert c.accel_term_A == 0.0
    assert c.deadband_term_A == pytest.approx(0.5e-3)
    assert i == pytest.approx(10.0 * 5e-5 + 0.5e-3)
    # At zero error the correction vanishes: no chatter at rest.
    c.compute(0.1, 0.0, 0.0, 0.1, 0.0, 0.0)
    assert c.deadband_term_A == 0.0


def test_output_is_limited_to_rated_current():
    c = TrackingController(gains())
    assert c.compute(0.2, 0, 0, 0.1, 0, 0) == pytest.approx(0.035) and c.saturated
    assert c.compute(0.0, 0, 0, 0.1, 0, 0) == pytest.approx(-0.035) and c.saturated
    assert c.unlimited_current_A < -0.035


def test_studenny_design_worked_values():
    """omega_n = 100, zeta = 0.7, K3 = 35 mA / 35 m/s^2 = 1 mA/(m/s^2) -> K1 = 1e4 mA/m, K2 = 140 mA/(m/s)."""
    axis = DaemonConfig().axes["x"]
    d = design(axis, 1e-3)
    assert d.k3_A_per_m_per_s2 == pytest.approx(1e-3)
    assert d.k1_A_per_m == pytest.approx(10.0)
    assert d.k2_A_per_m_per_s == pytest.approx(0.14)
    assert d.velocity_gain_rad_s == pytest.approx(400.0)
    # The friction gain puts eq. 14's pole at 4*omega_n for the design move.
    assert d.friction_gain * 1.5 * d.mean_speed_pow / axis.mechanics.mass_kg == pytest.approx(400.0)
    p1, p2 = closed_loop_poles(d.k1_A_per_m, d.k2_A_per_m_per_s, d.k3_A_per_m_per_s2)
    assert p1.real == pytest.approx(-70.0) and abs(p1) == pytest.approx(100.0)
    assert p2 == p1.conjugate()


def test_config_gains_override_design_and_pd_has_no_k3():
    cfg = DaemonConfig.model_validate({"axes": {"x": {"afc": {"k3_mA_per_m_per_s2": 2.0}}}})
    axis = cfg.axes["x"]
    afc = control_gains(axis, ControllerKind.AFC, 1e-3)
    assert afc.k3_A_per_m_per_s2 == pytest.approx(2e-3)
    assert afc.k1_A_per_m == pytest.approx(10.0)  # still designed
    assert control_gains(axis, ControllerKind.PD, 1e-3).k3_A_per_m_per_s2 == 0.0
    assert observer_params(axis, 1e-3).velocity_gain_rad_s == pytest.approx(400.0)


def test_eq33_finds_the_lag_of_a_delayed_response():
    t = np.arange(0, 1.0, 1e-3)
    xd = 0.05 * (1 - np.cos(2 * np.pi * t)) / 2
    lag_samples = 12
    x = np.concatenate([np.full(lag_samples, xd[0]), xd[:-lag_samples]]) + 1e-5 * np.sin(40 * t)
    rms, lag = lag_compensated_rms(t, x, xd, (0.1, 0.9), 0.05)
    assert lag == pytest.approx(0.012)
    assert rms == pytest.approx(1e-5 / math.sqrt(2), rel=0.05)
    m = tracking_metrics(t, x, xd, np.gradient(x, 1e-3), np.gradient(xd, 1e-3), 0.01 * np.ones_like(t),
                         (0.1, 0.9), 0.05)
    assert m.rms_position_unshifted_m > 10 * m.rms_position_m
    assert m.peak_current_A == pytest.approx(0.01)


def test_feedforward_terms_worked_values():
    """i_ff = v_d/K_v + accel_ff*a_d + a_hat*sgn_s(v_d)/(A K_p), added to either law."""
    from dataclasses import replace

    g = replace(gains(ControllerKind.PD, ith=0.0), velocity_ff_A_per_m_per_s=0.07, accel_ff_A_per_m_per_s2=2e-4,
                friction_ff_A_per_N=1e-5, friction_ff_velocity_m_per_s=1e-3)
    c = TrackingController(g)
    # e = 0, v_hat = v_d: feedback silent, only the feed-forward: 0.07*0.2 + 2e-4*3 + 1e-5*150 = 16.1 mA
    i = c.compute(x_d=0.1, v_d=0.2, a_d=3.0, x=0.1, v_hat=0.2, acc_hat=0.0, coulomb_param_N=150.0)
    assert c.feedforward_term_A == pytest.approx(0.014 + 0.0006 + 0.0015)
    assert i == pytest.approx(c.feedforward_term_A)
    # the friction term follows the *desired* direction, ramped over +-1 mm/s, never the measured one
    c.compute(x_d=0.1, v_d=-0.5e-3, a_d=0.0, x=0.1, v_hat=+0.3, acc_hat=0.0, coulomb_param_N=150.0)
    assert c.feedforward_term_A == pytest.approx(0.07 * -0.5e-3 + 1e-5 * 150.0 * -0.5)
    # at rest (v_d = 0) no friction current whatever the estimate: no relay at a hold
    c.compute(0.1, 0.0, 0.0, 0.1, 0.05, 0.0, coulomb_param_N=150.0)
    assert c.feedforward_term_A == 0.0
    # a negative a_hat (an observer transient) is not friction: ignored
    c.compute(0.1, 0.2, 0.0, 0.1, 0.2, 0.0, coulomb_param_N=-40.0)
    assert c.feedforward_term_A == pytest.approx(0.014)


def test_zero_feedforward_is_exactly_eqs_35_36():
    c0 = TrackingController(gains())
    i0 = c0.compute(0.1005, 0.2, 1.0, 0.1, 0.15, 3.0)
    c1 = TrackingController(gains())
    assert c1.compute(0.1005, 0.2, 1.0, 0.1, 0.15, 3.0, coulomb_param_N=300.0) == i0
    assert c1.feedforward_term_A == 0.0


def test_rest_deadzone_pushes_a_stuck_rod_only_at_rest_and_beyond_one_count():
    """Desired-velocity mode: at rest, i_th on sgn(e) ramped in beyond dz; nothing within +-dz (the
    certificate's small-signal loop) and nothing while the reference moves."""
    from dataclasses import replace

    g = replace(gains(ControllerKind.PD, ith=2e-3), deadband_on_error=False, rest_deadzone_m=25e-6)
    c = TrackingController(g)
    c.compute(x_d=0.1 + 37.5e-6, v_d=0.0, a_d=0.0, x=0.1, v_hat=0.0, acc_hat=0.0)
    assert c.deadband_term_A == pytest.approx(1e-3)  # half-way up the ramp
    c.compute(x_d=0.1 - 80e-6, v_d=0.0, a_d=0.0, x=0.1, v_hat=0.0, acc_hat=0.0)
    assert c.deadband_term_A == pytest.approx(-2e-3)  # full i_th, the error's sign
    c.compute(x_d=0.1 + 20e-6, v_d=0.0, a_d=0.0, x=0.1, v_hat=0.0, acc_hat=0.0)
    assert c.deadband_term_A == 0.0  # within one count: and off from here ...
    c.compute(x_d=0.1 + 37.5e-6, v_d=0.0, a_d=0.0, x=0.1, v_hat=0.0, acc_hat=0.0)
    assert c.deadband_term_A == 0.0  # ... through a one-count flicker ...
    c.compute(x_d=0.1 - 80e-6, v_d=0.0, a_d=0.0, x=0.1, v_hat=0.0, acc_hat=0.0)
    assert c.deadband_term_A == pytest.approx(-2e-3)  # ... until the rod rests beyond two counts
    # moving reference (v_d = 0.1 m/s > D_v): no breakaway term at all, whatever the error
    c.compute(x_d=0.1 + 80e-6, v_d=0.1, a_d=0.0, x=0.1, v_hat=0.1, acc_hat=0.0)
    assert c.deadband_term_A == 0.0
    # off (dz = 0): no term at rest
    c0 = TrackingController(replace(g, rest_deadzone_m=0.0))
    c0.compute(x_d=0.1 + 80e-6, v_d=0.0, a_d=0.0, x=0.1, v_hat=0.0, acc_hat=0.0)
    assert c0.deadband_term_A == 0.0


def test_rest_push_never_takes_the_current_past_the_supervisions_motion_threshold():
    """A rod held by static friction at a current the frozen-sensor check reads as flow would trip it
    (position_motion_mismatch, seen in a real-time fish run): the at-rest push stops at the cap."""
    from dataclasses import replace

    g = replace(gains(ControllerKind.PD, ith=2e-3), deadband_on_error=False, rest_deadzone_m=25e-6,
                rest_current_cap_A=2.25e-3)
    c = TrackingController(g)
    # e = 80 um: K1 e = 0.8 mA, the push 2 mA would make 2.8 mA; capped at 2.25 mA in all
    i = c.compute(x_d=0.1 + 80e-6, v_d=0.0, a_d=0.0, x=0.1, v_hat=0.0, acc_hat=0.0)
    assert i == pytest.approx(2.25e-3) and c.deadband_term_A == pytest.approx(1.45e-3)
    i = c.compute(x_d=0.1 - 80e-6, v_d=0.0, a_d=0.0, x=0.1, v_hat=0.0, acc_hat=0.0)
    assert i == pytest.approx(-2.25e-3)
    # K1 e alone beyond the cap: no push at all, and K1 e is not cut (the cap is the push's only)
    i = c.compute(x_d=0.1 + 300e-6, v_d=0.0, a_d=0.0, x=0.1, v_hat=0.0, acc_hat=0.0)
    assert c.deadband_term_A == 0.0 and i == pytest.approx(3e-3)
