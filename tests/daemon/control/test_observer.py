"""The combined observer (paper section IV) against hand-worked values and a synthetic plant.

The synthetic plant is inverse dynamics: a prescribed sinusoidal motion x(t) and the applied force
that produces it against pure Coulomb friction, F_a = M*x'' + a*sgn(x'). The observer sees the
position quantised like the Temposonics (25 um) and F_a, exactly as it sees the real machine.
"""

import math

import pytest

from daemon.control.observer import CombinedObserver, ObserverParams, friction_decay, friction_pole_rad_s

M = 25.0
DT = 1e-3


def params(**kw):
    base = {"mass_kg": M, "velocity_gain_rad_s": 400.0, "friction_gain": 20000.0, "friction_exponent": 1.5,
            "threshold_velocity_m_per_s": 0.02, "sample_period_s": DT}
    base.update(kw)
    return ObserverParams(**base)


def sinusoid(amplitude_m=0.04, period_s=1.0, coulomb_N=200.0, seconds=3.0, quantum_m=25e-6):
    w = 2 * math.pi / period_s
    for k in range(int(seconds / DT)):
        t = k * DT
        x = 0.15 + amplitude_m * math.sin(w * t)
        v = amplitude_m * w * math.cos(w * t)
        a = -amplitude_m * w * w * math.sin(w * t)
        f_a = M * a + coulomb_N * (1.0 if v > 0 else -1.0)
        yield k, t, round(x / quantum_m) * quantum_m, v, a, f_a


def test_euler_step_worked_values():
    """One update by hand: x_f, v_hat, Friedland-Park z, lam and acc_hat (eqs. 8-10, 15-18)."""
    p = params(velocity_gain_rad_s=500.0, friction_gain=1000.0)
    obs = CombinedObserver(p)
    obs.reset(0.1, 0.0, 0)
    obs.z = 50.0
    obs.update(0.1001, 300.0, DT, 1)
    # Velocity filter: v_hat = k_v*(x - x_f) = 500*1e-4 = 0.05 m/s; x_f += 0.5*1e-4.
    assert obs.velocity_m_per_s == pytest.approx(0.05)
    assert obs.filtered_position_m == pytest.approx(0.10005)
    # a_hat before = z - k|v|^1.5 = 50 - 1000*0.05^1.5; g = k*mu*|v|^0.5/M.
    a_before = 50.0 - 1000.0 * 0.05 ** 1.5
    g = 1000.0 * 1.5 * 0.05 ** 0.5 / M
    z = 50.0 + g * DT * (300.0 - a_before)
    a_hat = z - 1000.0 * 0.05 ** 1.5
    assert obs.z == pytest.approx(z)
    assert obs.coulomb_param_N == pytest.approx(a_hat)
    assert obs.coulomb_friction_N == pytest.approx(a_hat)
    w = (300.0 - a_hat) / M
    assert obs.w_m_per_s2 == pytest.approx(w)
    # |v_hat| = 0.05 > D_v: lam = 0, acc_hat = w, F_net = F_c_hat.
    assert obs.static_weight == 0.0
    assert obs.accel_m_per_s2 == pytest.approx(w)


def test_static_friction_interpolation_inside_threshold():
    obs = CombinedObserver(params())
    obs.reset(0.1, 0.0, 0)
    obs.update(0.1 + 0.01 / 400 / 1.0, 500.0, DT, 1)  # v_hat = 0.01 m/s = D_v/2
    assert obs.velocity_m_per_s == pytest.approx(0.01)
    assert obs.static_weight == pytest.approx(0.5)
    assert obs.net_friction_N == pytest.approx(0.5 * 500.0 + 0.5 * obs.coulomb_friction_N)
    assert obs.accel_m_per_s2 == pytest.approx(0.5 * obs.w_m_per_s2)
    # At rest the whole applied force is static friction: no acceleration (eq. 18 with lam = 1).
    obs2 = CombinedObserver(params())
    obs2.reset(0.1, 0.0, 0)
    obs2.update(0.1, 800.0, DT, 1)
    assert obs2.static_weight == 1.0 and obs2.accel_m_per_s2 == 0.0


@pytest.mark.parametrize("quantum_m, max_rms_accel", [(1e-12, 0.6), (25e-6, 1.5)])
def test_converges_to_known_coulomb_friction_and_estimates_velocity(quantum_m, max_rms_accel):
    """With an ideal sensor the acceleration estimate is good; with the 25 um quantum it is noisy,
    since a_hat = z - k|v_hat|^mu passes velocity noise through k*mu*|v|^(mu-1) (the paper's Fig. 17(c)
    shows the same high-frequency content), but the friction level still converges."""
    obs = CombinedObserver(params())
    errs_v, errs_a, est = [], [], []
    for k, t, xq, v, a, f_a in sinusoid(coulomb_N=200.0, quantum_m=quantum_m):
        obs.update(xq, f_a, t, k)
        if t > 1.0 and abs(v) > 0.1:  # away from reversals, after the start transient
            est.append(obs.coulomb_param_N)
            errs_v.append(obs.velocity_m_per_s - v)
            errs_a.append(obs.accel_m_per_s2 - a)
    mean_est = sum(est) / len(est)
    assert mean_est == pytest.approx(200.0, rel=0.05)
    # Velocity filter lag 1/k_v = 2.5 ms on a 0.25 m/s, 1 Hz sinusoid: error ~ v*w/k_v ~ 4 mm/s.
    rms_v = math.sqrt(sum(e * e for e in errs_v) / len(errs_v))
    assert rms_v < 0.01
    rms_a = math.sqrt(sum(e * e for e in errs_a) / len(errs_a))
    assert rms_a < max_rms_accel  # the acceleration amplitude is 0.04*(2 pi)^2 = 1.58 m/s^2


def test_convergence_rate_matches_eq_12():
    """Paper section V-B: reset the friction estimate mid-move; eq. 12 predicts the decay.

    The prediction uses the observer's own |v_hat| (as the paper used recorded data), and the time at
    which it reaches 0.67 % (ln(1/0.0067) ~ 5 time constants) must match the simulated one within 10 %.
    """
    p = params(friction_gain=4000.0)
    obs = CombinedObserver(p)
    true_a = 200.0
    t_reset = 2.05  # just after a velocity reversal: a whole half-period of motion ahead
    speeds, errors = [], []
    for k, t, xq, _v, _a, f_a in sinusoid(amplitude_m=0.04, period_s=1.0, coulomb_N=true_a, seconds=2.5):
        if abs(t - t_reset) < DT / 2:
            obs.set_friction_estimate(0.0)
        obs.update(xq, f_a, t, k)
        if t >= t_reset:
            speeds.append(abs(obs.velocity_m_per_s))
            errors.append(abs(obs.coulomb_param_N - true_a) / true_a)
    predicted = friction_decay(p.friction_gain, p.friction_exponent, M, speeds, DT)
    t_pred = next(i for i, e in enumerate(predicted) if e <= 0.0067) * DT
    t_sim = next(i for i, e in enumerate(errors) if e <= 0.0067) * DT
    assert t_pred > 0.02  # a meaningful decay, many samples long
    assert t_sim == pytest.approx(t_pred, rel=0.10)
    # And eq. 14's pole gives the same order of time constant.
    pole = friction_pole_rad_s(p.friction_gain, p.friction_exponent, M, speeds[: int(t_pred / DT)])
    assert 5.0 / pole == pytest.approx(t_pred, rel=0.25)


def test_stale_sample_holds_estimates_and_counts():
    obs = CombinedObserver(params())
    obs.reset(0.1, 0.0, 0)
    obs.update(0.1001, 300.0, DT, 1)
    v = obs.velocity_m_per_s
    obs.update(0.5, 9999.0, 2 * DT, 1)  # same seq: not a new measurement
    assert obs.velocity_m_per_s == v and obs.stale_ticks == 1


def test_late_sample_integrates_the_measured_interval():
    """A sample 3 ms after the previous one is one 3 ms step at the nominal decay per second: from
    rest, the filter's step response (1 - (1 - k_v dt0)**3) of the 3 ms mean speed."""
    a = CombinedObserver(params(velocity_gain_rad_s=200.0))
    a.reset(0.1, 0.0, 0)
    a.update(0.1003, 0.0, 3 * DT, 1)
    assert a.dt_used_s == pytest.approx(3 * DT)
    assert a.velocity_m_per_s == pytest.approx((1.0 - 0.8 ** 3) * 0.1)
    # x_f where the nominal step would have left it with this v_hat: x - x_f = (1 - k_v dt0) v/k_v
    assert a.filtered_position_m == pytest.approx(0.1003 - 0.8 * a.velocity_m_per_s / 200.0)
    b = CombinedObserver(params(velocity_gain_rad_s=1500.0))
    b.reset(0.1, 0.0, 0)
    b.update(0.1003, 0.0, 3 * DT, 1)  # k_v*dt0 = 1.5 -> capped to a deadbeat step: v = dx/dt
    assert b.velocity_m_per_s == pytest.approx(0.1)
    assert b.filtered_position_m == pytest.approx(0.1003)
    c = CombinedObserver(params())
    c.reset(0.1, 0.0, 0)
    c.set_friction_estimate(50.0)
    c.update(0.102, 0.0, 1.0, 1)  # a 1 s gap: its mean speed, the decays integrate only max_dt_s
    assert c.dt_used_s == pytest.approx(1.0)  # reported uncapped: a twin fed from the rows repeats it
    q = (1.0 - 400.0 * DT) ** (c.p.max_dt_s / DT)
    assert c.velocity_m_per_s == pytest.approx((1.0 - q) * 0.002)


def _cruising(speed_m_per_s=0.18, force_N=150.0, n=400):
    """An observer converged on a constant-velocity ramp at the nominal period, and its clock."""
    obs = CombinedObserver(params())
    obs.reset(0.1, 0.0, 0)
    for k in range(1, n):
        obs.update(0.1 + speed_m_per_s * k * DT, force_N, k * DT, k)
    return obs, (n - 1) * DT, n - 1


@pytest.mark.parametrize("intervals_ms", [(2.0,), (1.5, 0.5), (3.0, 1.0, 2.0), (0.5, 0.5, 4.0)])
def test_late_samples_on_a_ramp_do_not_jump_the_estimates(intervals_ms):
    """A late sample on a constant-velocity ramp is a longer ramp: v_hat, a_hat and acc_hat stay
    where they were (the paper's Euler step took the extra travel for speed: +40 % at 2 ms, and
    a_hat = z - k|v|^mu turned that into an acc_hat of tens of m/s^2)."""
    speed, force = 0.18, 150.0
    obs, t, k = _cruising(speed, force)
    v0, a0, acc0 = obs.velocity_m_per_s, obs.coulomb_param_N, obs.accel_m_per_s2
    assert v0 == pytest.approx(speed, rel=1e-9)
    for dt_ms in intervals_ms:
        t += dt_ms * 1e-3
        k += 1
        obs.update(0.1 + speed * t, force, t, k)
        assert obs.velocity_m_per_s == pytest.approx(speed, rel=1e-9)
        assert obs.coulomb_param_N == pytest.approx(a0, abs=1e-6)
        assert obs.accel_m_per_s2 == pytest.approx(acc0, abs=1e-6)
    for _ in range(3):  # and the nominal steps after it carry on from the same state
        t += DT
        k += 1
        obs.update(0.1 + speed * t, force, t, k)
        assert obs.velocity_m_per_s == pytest.approx(speed, rel=1e-9)
        assert obs.accel_m_per_s2 == pytest.approx(acc0, abs=1e-6)


def test_a_two_period_sample_decays_like_two_nominal_ones():
    """The same decay per second at any interval: one 2 ms update of the velocity filter and of the
    friction error (v and F held) equals two 1 ms updates."""
    speed, force = 0.1, 200.0
    one, t, k = _cruising(speed, force)
    two, _, _ = _cruising(speed, force)
    for obs in (one, two):
        obs.set_friction_estimate(50.0)
    x_next = 0.1 + speed * (t + 2 * DT) + 1e-4  # a step in position too: the filter's decay shows
    one.update(x_next, force, t + 2 * DT, k + 1)
    # two nominal steps: the first sees the ramp's midpoint (the same interpolation a late sample implies)
    two.update(0.5 * (two.last_position_m + x_next), force, t + DT, k + 1)
    two.update(x_next, force, t + 2 * DT, k + 2)
    assert one.velocity_m_per_s == pytest.approx(two.velocity_m_per_s, rel=1e-9)
    # the friction error's decay uses |v_hat| of its own step; compare with the speed held
    g = one.p.friction_gain * one.p.friction_exponent * speed ** 0.5 / M
    e0 = 50.0 - force
    held, _, _ = _cruising(speed, force)
    held.set_friction_estimate(50.0)
    held.update(0.1 + speed * (t + 2 * DT), force, t + 2 * DT, k + 1)
    assert held.coulomb_param_N - force == pytest.approx(e0 * (1.0 - g * DT) ** 2, rel=1e-6)


def test_a_twin_fed_the_reported_intervals_repeats_the_observer_through_a_long_gap():
    """The real-time sinusoid experiments run a twin observer from the telemetry rows, on the intervals
    the live one reports (``dt_used_s``, the row's ``observer_dt_s``): it must repeat every step, a gap
    longer than ``max_dt_s`` included (its decays are capped, its finite difference is not)."""
    live, twin = CombinedObserver(params()), CombinedObserver(params())
    live.reset(0.1, 0.0, 0, 100.0)
    twin.reset(0.1, 0.0, 0, 100.0)
    t_twin = 0.0
    times_ms = [1, 2, 3, 5, 6, 13, 14, 15, 16.5, 17]
    for k, t_ms in enumerate(times_ms, start=1):
        t = t_ms * 1e-3
        x, f = 0.1 + 0.05 * t, 120.0 + 10.0 * k
        live.update(x, f, t, k)
        t_twin += live.dt_used_s
        twin.update(x, f, t_twin, k)
        assert (twin.velocity_m_per_s, twin.coulomb_param_N, twin.accel_m_per_s2) == pytest.approx(
            (live.velocity_m_per_s, live.coulomb_param_N, live.accel_m_per_s2), rel=1e-12, abs=1e-12)
