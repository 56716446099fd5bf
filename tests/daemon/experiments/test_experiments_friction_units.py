"""Unit checks of the commissioning experiments' off-line pieces, on signals whose answer is known.

- the delay-free low-pass filter and differentiator (paper section V-A): zero phase, unity gain in
  the pass band, stop band, edges;
- the off-line Friedland-Park observer (eqs. 8-10) against the live ``CombinedObserver`` step for
  step, its convergence to a constant Coulomb friction, and the decay of a reset against eq. 12;
- the Coulomb/viscous fit, the hysteresis width, the time to a fraction;
- the sinusoid reference of eqs. 19-20 (our form);
- ``--set`` parsing and ``tune --from``'s arithmetic.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from daemon.config import load_config
from daemon.control.observer import CombinedObserver, ObserverParams, friction_decay
from daemon.experiments.cli import UsageError, experiment_settings
from daemon.experiments.convergence import eq12_decay
from daemon.experiments.friction_id import (
    friedland_park_offline,
    hysteresis_width_N,
    sliding_fit,
    time_to_fraction,
)
from daemon.experiments.offline import lowpass_derivative, lowpass_zero_phase
from daemon.experiments.sine_run import SinusoidReference

DT = 1e-3


def test_lowpass_is_zero_phase_with_unity_passband_and_a_stop_band():
    t = np.arange(0, 20, DT)
    slow = np.sin(2 * np.pi * 0.5 * t)  # far below the 5 Hz cutoff
    fast = np.sin(2 * np.pi * 40.0 * t)  # far above
    y = lowpass_zero_phase(slow + 0.3 * fast, DT, 5.0)
    core = slice(3000, -3000)
    # no lag: the output lines up with the slow input sample for sample
    assert np.max(np.abs(y[core] - slow[core])) < 2e-3
    # the fast component is gone
    resid = y - slow
    assert np.sqrt(np.mean(resid[core] ** 2)) < 1e-3
    # a ramp passes unchanged right to the ends (odd-reflection padding keeps the slope)
    ramp = 0.01 * t
    assert np.max(np.abs(lowpass_zero_phase(ramp, DT, 5.0) - ramp)) < 1e-9
    with pytest.raises(ValueError, match="Nyquist"):
        lowpass_zero_phase(slow, DT, 600.0)


def test_lowpass_derivative_of_a_quantised_sinusoid_has_no_lag():
    t = np.arange(0, 10, DT)
    x = 0.02 * np.sin(2 * np.pi * 0.5 * t)
    xq = np.round(x / 25e-6) * 25e-6  # the Temposonics quantum
    v_true = 0.02 * 2 * np.pi * 0.5 * np.cos(2 * np.pi * 0.5 * t)
    v = lowpass_derivative(xq, DT, 10.0)
    core = slice(500, -500)
    assert np.sqrt(np.mean((v[core] - v_true[core]) ** 2)) < 0.02 * np.max(np.abs(v_true))
    # the best alignment with the truth is at zero shift (a causal filter would lag)
    errs = [np.mean((v[600:-600] - v_true[600 - k:len(v_true) - 600 - k]) ** 2) for k in range(20)]
    assert int(np.argmin(errs)) == 0


def _observer_params(k: float = 3000.0) -> ObserverParams:
    return ObserverParams(mass_kg=22.0, velocity_gain_rad_s=400.0, friction_gain=k, friction_exponent=1.5,
                          threshold_velocity_m_per_s=0.02, sample_period_s=DT)


def test_offline_friedland_park_is_the_live_observers_friction_step():
    """Fed the live observer's own velocity estimate, the off-line F-P gives its a_hat sample for sample."""
    p = _observer_params(20000.0)
    obs = CombinedObserver(p)
    rng = np.random.default_rng(3)
    t = np.arange(0, 3, DT)
    x = 0.1 + 0.03 * np.sin(2 * np.pi * 0.7 * t)
    x = np.round(x / 25e-6) * 25e-6
    f_a = 150 * np.sign(np.cos(2 * np.pi * 0.7 * t)) + rng.normal(0, 5, t.size)
    obs.reset(x[0], t[0], 0)
    v_hat, a_live = np.empty(t.size), np.empty(t.size)
    for i in range(t.size):
        obs.update(x[i], f_a[i], t[i], i + 1)
        v_hat[i], a_live[i] = obs.velocity_m_per_s, obs.coulomb_param_N
    a_off = friedland_park_offline(v_hat, f_a, t, p.friction_gain, p.friction_exponent, p.mass_kg)
    assert np.max(np.abs(a_off - a_live)) < 1e-9


def test_offline_friedland_park_converges_to_the_coulomb_level_and_a_reset_decays_as_eq12():
    # a mass with pure Coulomb friction 120 N driven by a known force: F_a - F_c sgn v = M a
    t = np.arange(0, 4, DT)
    v = 0.1 * np.sin(2 * np.pi * 0.5 * t) + 0.12  # always moving forward: sgn v = +1
    a = np.gradient(v, DT)
    f_a = 22.0 * a + 120.0
    k, mu, m = 2000.0, 1.5, 22.0
    a_hat = friedland_park_offline(v, f_a, t, k, mu, m)
    assert a_hat[-1] == pytest.approx(120.0, abs=0.5)
    r = 2000
    a_reset = friedland_park_offline(v, f_a, t, k, mu, m, reset_index=r, reset_value_N=0.0)
    e = (a_reset[r:] - a_hat[r:]) / (0.0 - a_hat[r - 1])
    # the discrete decay: each step multiplies the error by (1 - k mu |v|^(mu-1) dt / M) (eq. 11, Euler)
    steps = 1.0 - k * mu * np.abs(v[r:]) ** (mu - 1) * DT / m
    assert np.allclose(e, np.cumprod(steps), rtol=1e-6, atol=1e-9)
    # and eq. 12's exponential is its continuous limit (within the Euler error over the decay)
    pred = eq12_decay(v[r:], DT, k, mu, m)
    ref = friction_decay(k, mu, m, list(v[r:r + 400]), DT)
    assert np.allclose(pred[:399], ref[1:400], rtol=1e-9)  # same equation, two implementations
    t_meas = time_to_fraction(t[r:] - t[r], e, 0.0067)
    t_pred = time_to_fraction(t[r:] - t[r], pred, 0.0067)
    assert t_meas is not None and t_pred is not None
    assert abs(t_meas - t_pred) <= 0.05 * t_pred + DT


def test_sliding_fit_recovers_coulomb_and_viscous_and_needs_enough_samples():
    rng = np.random.default_rng(1)
    v = rng.uniform(-0.3, 0.3, 5000)
    f = np.sign(v) * (150.0 + 120.0 * np.abs(v) + 180.0 * np.exp(-(v / 0.01) ** 2)) + rng.normal(0, 5, v.size)
    fit = sliding_fit(v[v > 0], f[v > 0], 0.05)
    assert fit is not None
    assert fit.coulomb_N == pytest.approx(150.0, abs=2.0)
    assert fit.viscous_N_s_per_m == pytest.approx(120.0, abs=10.0)
    assert sliding_fit(v[:10], f[:10], 0.05) is None


def test_hysteresis_width_measures_the_gap_between_branches():
    t = np.arange(0, 10, DT)
    v = 0.005 * (1 - np.cos(2 * np.pi * 0.1 * t))  # one rise and fall, always >= 0
    rising = np.gradient(v, DT) > 0
    f = 300.0 - 2000.0 * v + np.where(rising, 12.0, -12.0)  # branches 24 N apart
    h = hysteresis_width_N(v, f, +1, DT)
    assert h is not None and h["mean_N"] == pytest.approx(24.0, abs=0.5) and h["signed_mean_N"] > 0
    assert hysteresis_width_N(v, 300.0 - 2000.0 * v, +1, DT)["mean_N"] < 0.05  # single-valued: no gap
    assert hysteresis_width_N(-v, f, +1, DT) is None  # nothing moves in that direction


def test_sinusoid_reference_is_eqs_19_20_and_rests_at_both_ends():
    ref = SinusoidReference(1.0, 0.15, 0.05, 2.0, 2)
    assert ref.state_at(0.5) == (pytest.approx(0.10), 0.0, 0.0)
    assert ref.state_at(5.5) == (pytest.approx(0.10), 0.0, 0.0)
    ts = np.arange(1.0, 5.0, DT)
    xs = np.array([ref.state_at(t)[0] for t in ts])
    vs = np.array([ref.state_at(t)[1] for t in ts])
    acs = np.array([ref.state_at(t)[2] for t in ts])
    assert np.max(np.abs(np.gradient(xs, DT)[5:-5] - vs[5:-5])) < 1e-4
    assert np.max(np.abs(np.gradient(vs, DT)[5:-5] - acs[5:-5])) < 1e-3
    assert xs.max() == pytest.approx(0.20, abs=1e-6) and xs.min() == pytest.approx(0.10, abs=1e-6)
    ref.evaluate(1.5)  # a quarter period in: the peak velocity A*w
    assert ref.velocity_m_per_s == pytest.approx(0.05 * math.pi)


def test_set_overrides_are_validated_and_name_the_field():
    cfg = load_config()
    s = experiment_settings(cfg, "quasistatic", "y", ["period_s=20", "amplitude_mA=2"])
    assert (s.period_s, s.amplitude_mA, s.axis) == (20.0, 2.0, "y")
    with pytest.raises(UsageError, match="no such field.*periode_s|periode_s.*no such field"):
        experiment_settings(cfg, "quasistatic", None, ["periode_s=20"])
    with pytest.raises(UsageError, match=r"experiments\.quasistatic\.period_s"):
        experiment_settings(cfg, "quasistatic", None, ["period_s=-1"])
    with pytest.raises(UsageError, match="FIELD=VALUE"):
        experiment_settings(cfg, "convergence", None, ["reset_at_s"])
    c = experiment_settings(cfg, "convergence", None, ["reset_at_s=2.5", "cycles=3"])
    assert (c.reset_at_s, c.cycles) == (2.5, 3)
