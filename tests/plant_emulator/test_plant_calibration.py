"""The plant's calibration: every row of the table in docs/results.md ("Plant calibration").

The plant is fitted to what the paper observed on its machine (sections V and VII), one observable per
parameter group; this file checks each row, on the plant of config/plant.toml:

1. Table II's PD (K1 = 1e4 mA/m, K2 = 110 mA/(m/s)) is stable at 0, 1 and 2 samples of loop delay
   (the stability certificate) and lags 12 +- 1 ms on the compare move (flow gain);
2. the quasi-static test (2.5 mA sinusoid, 100 s period, open loop) moves only above about 2 mA, the
   threshold the valve's null pressure gain and the breakaway force predict (``deadband``), and sticks
   at the reversals; with static friction removed the threshold falls well below (to the Coulomb share);
3. dynamic friction at 0.2 m/s is about 48 % of the breakaway force;
4. a P controller (10 mA/mm) on a slow sinusoid dwells at the reversals (flat peaks);
5. the friction-velocity curve: Coulomb-like with hysteresis and a soft stick-to-slip transition;
6. the oil-spring mode near the computed natural frequency, damped by the flow-pressure coefficient.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from daemon.config import load_config
from daemon.control.controllers import ControllerKind
from daemon.control.gains import table_ii_pd as gains_table_ii_pd
from daemon.experiments.compare import run_one
from daemon.experiments.limit_cycle import certify
from plant_emulator.deadband import threshold_current_A
from plant_emulator.friction import lugre, stribeck_N
from plant_emulator.linear import linearise
from plant_emulator.model import AxisPlant
from plant_emulator.params import load_plant_params

PERIOD_S, AMPLITUDE_A = 100.0, 2.5e-3  # the paper's quasi-static test (section V-A)
GROSS_M = 0.5e-3  # gross motion: 20 sensor counts (pre-sliding alone stays below ~0.1 mm)


@pytest.fixture(scope="module")
def params():
    return load_plant_params()


@pytest.fixture(scope="module")
def cfg():
    return load_config()


def table_ii_pd(cfg):
    return gains_table_ii_pd(cfg.axes["x"], cfg.sample_period_s)


def quasistatic_run(params, duration_s: float):
    """Open loop, i = 2.5 mA sin(2 pi t / 100 s), from mid-stroke: (t, i, x, v, friction)."""
    plant = AxisPlant(params, seed=1)
    n = int(round(duration_s / 1e-3))
    out = np.empty((5, n))
    for k in range(n):
        i = AMPLITUDE_A * math.sin(2 * math.pi * k * 1e-3 / PERIOD_S)
        plant.step(i)
        out[:, k] = (k * 1e-3 + 1e-3, i, plant.position_m, plant.velocity_m_per_s, plant.friction_N)
    return out


def motion_onset_A(run, sign: int, i0: int, x_rest: float) -> float:
    """The current at which the motion that takes the rod GROSS_M from rest started: the last sample
    before the gross motion at which the velocity was still below 0.2 mm/s."""
    _, i, x, v, _ = run
    k_gross = i0 + int(np.argmax(sign * (x[i0:] - x_rest) > GROSS_M))
    assert sign * (x[k_gross] - x_rest) > GROSS_M, "no gross motion"
    slow = np.flatnonzero(sign * v[i0:k_gross] <= 2e-4)
    return float(sign * i[i0 + slow[-1] + 1])


@pytest.fixture(scope="module")
def quasistatic(params):
    return quasistatic_run(params, PERIOD_S)


@pytest.fixture(scope="module")
def quasistatic_no_stiction(params):
    """The same test with static friction removed (breakaway = Coulomb level): the first quarter."""
    p = load_plant_params(None, [f"friction.static_N={params.friction.coulomb_N!r}"])
    return p, quasistatic_run(p, 0.3 * PERIOD_S)


def test_table_ii_pd_is_certified_at_zero_one_and_two_samples_of_delay(cfg):
    cert = certify(cfg, "x", table_ii_pd(cfg), delays=(0, 1, 2), with_margins=False)
    w = cert.worst
    print(f"Table II PD: worst |z| {w.radius:.4f} ({w.pole_Hz:.0f} Hz) at {w.velocity_m_per_s:+.2f} m/s, "
          f"x {w.position_m:.3f} m, delay {w.delay_samples}; lap-free hold {cert.ripple.position_pp_counts:.0f} counts")
    assert {r.delay_samples for r in cert.rows} == {0, 1, 2}
    assert cert.ok, (w, cert.ripple)


def test_table_ii_pd_lags_12_ms_on_the_compare_move(cfg):
    m = run_one(cfg, ControllerKind.PD, "embedded", gains=table_ii_pd(cfg)).metrics
    print(f"Table II PD on the compare move: lag {m.lag_s * 1e3:.1f} ms, eq. 33 {m.rms_position_m * 1e3:.4f} mm, "
          f"peak current {m.peak_current_A * 1e3:.1f} mA")
    assert m.lag_s == pytest.approx(0.012, abs=0.0011)
    assert m.peak_current_A < cfg.axes["x"].valve.rated_current_mA * 1e-3  # within the valve's current


def test_quasistatic_moves_only_above_about_2_mA_and_sticks_at_reversals(quasistatic, params):
    t, i, x, v, f = quasistatic
    x0 = params.initial_position_m
    half = len(t) // 2
    th_pos = motion_onset_A(quasistatic, 1, 0, x0)
    th_neg = motion_onset_A(quasistatic, -1, half, x[half])
    predicted = [threshold_current_A(params, params.friction.static_N, s) for s in (1, -1)]
    print(f"quasi-static: motion starts at {th_pos * 1e3:.2f} mA (+), {th_neg * 1e3:.2f} mA (-); "
          f"predicted from the breakaway force and the null pressure gain {predicted[0] * 1e3:.2f}, "
          f"{predicted[1] * 1e3:.2f} mA; travel {x.min() * 1e3:.1f} .. {x.max() * 1e3:.1f} mm")
    for th, pred in zip((th_pos, th_neg), predicted, strict=True):
        assert 1.7e-3 < th < 2.4e-3
        # static friction against the pressure gain (the breakaway varies 4 % per stroke)
        assert th == pytest.approx(pred, rel=0.1)
    # below 1.5 mA only the pre-sliding of the contacts (no gross motion)
    below = t < PERIOD_S * math.asin(1.5 / 2.5) / (2 * math.pi)
    assert np.abs(x[below] - x0).max() < 0.2 * GROSS_M
    # stick at the reversals: around each zero crossing of the current the rod stands still
    for t_rev in (50.0, 100.0):
        window = (t > t_rev - 3.0) & (t < min(t_rev + 3.0, t[-1]))
        assert np.ptp(x[window]) < 0.1e-3, t_rev
        assert np.abs(v[window]).max() < 1e-3, t_rev
    # it does move, both ways, and stays inside the stroke
    assert x.max() - x0 > 0.02 and x[half] - x[half:].min() > 0.02
    assert 0.005 < x.min() and x.max() < params.cylinder.stroke_m - 0.005


def test_without_static_friction_the_threshold_falls_well_below(quasistatic, quasistatic_no_stiction, params):
    """The paper: the deadband is mainly static friction. Removing it leaves the Coulomb share (and the
    torque-motor play), less than half of the threshold."""
    p, run = quasistatic_no_stiction
    th = motion_onset_A(quasistatic, 1, 0, params.initial_position_m)
    th0 = motion_onset_A(run, 1, 0, p.initial_position_m)
    predicted = threshold_current_A(p, p.friction.coulomb_N)
    print(f"threshold {th * 1e3:.2f} mA with static friction, {th0 * 1e3:.2f} mA without "
          f"({100 * th0 / th:.0f} %; predicted {predicted * 1e3:.2f} mA)")
    assert th0 < 0.5 * th
    assert th0 == pytest.approx(predicted, rel=0.15)


def test_dynamic_friction_at_0_2_m_per_s_is_about_48_percent_of_breakaway(quasistatic, params):
    breakaway_N = float(np.abs(quasistatic[4]).max())
    plant = AxisPlant(params, seed=1, initial_position_m=0.02)
    for _ in range(300):
        plant.step(0.024)  # ~0.2 m/s with the calibrated flow gain
    v, f = plant.velocity_m_per_s, plant.friction_N
    print(f"breakaway {breakaway_N:.0f} N (quasi-static), friction at {v:.3f} m/s: {f:.0f} N "
          f"({100 * f / breakaway_N:.0f} %)")
    assert v == pytest.approx(0.2, abs=0.02)
    assert abs(plant.acceleration_m_per_s2) < 5.0  # steady
    assert 0.42 < f / breakaway_N < 0.54


def _flat_s(sig: np.ndarray, centre: float, band_m: float = 50e-6) -> list[float]:
    """For each extremum of ``sig`` away from ``centre``: how long it stays within ``band_m`` of it."""
    out = []
    for k in range(1, len(sig) - 1):
        is_peak = sig[k] >= sig[k - 1] and sig[k] > sig[k + 1]
        is_trough = sig[k] <= sig[k - 1] and sig[k] < sig[k + 1]
        if not (is_peak or is_trough) or abs(sig[k] - centre) < 0.375 * np.ptp(sig):  # not a wiggle mid-way
            continue
        a, b = k, k
        while a > 0 and abs(sig[a] - sig[k]) < band_m:
            a -= 1
        while b < len(sig) - 1 and abs(sig[b] - sig[k]) < band_m:
            b += 1
        out.append((b - a) * 1e-3)
    return out


def test_p_controller_on_a_sinusoid_has_flat_peaks(params):
    """Paper section V-B: under a low-gain P controller the peaks are flat: at each reversal the rod
    stops in the static-friction regime until the current has swung through the deadband."""
    plant = AxisPlant(params, seed=1)
    kp, f_Hz, amp, x0 = 10.0, 0.5, 0.02, plant.position_m  # 10 A/m = 10 mA/mm
    xd, x = [], []
    for k in range(6000):
        xdk = x0 + amp * math.sin(2 * math.pi * f_Hz * k * 1e-3)
        xm = plant.calibration.position_m(plant.measure().position_counts)
        plant.step(max(-0.0357, min(0.0357, kp * (xdk - xm))))
        xd.append(xdk)
        x.append(plant.position_m)
    xd_a, x_a = np.array(xd[2000:]), np.array(x[2000:])
    flat, flat_ideal = _flat_s(x_a, x0), _flat_s(xd_a, x0)
    print(f"P 10 mA/mm on 0.5 Hz, 20 mm: within 2 counts of each peak for "
          f"{', '.join(f'{1e3 * s:.0f}' for s in flat)} ms (the reference: {1e3 * flat_ideal[0]:.0f} ms)")
    assert len(flat) == len(flat_ideal) == 4  # two peaks, two troughs in 4 s
    assert min(flat) > 1.3 * max(flat_ideal)
    assert np.abs(x_a - xd_a).max() < 3e-3  # it tracks: stable, bounded error


def test_friction_velocity_hysteresis_and_soft_transition(params):
    fr = params.friction
    inv_vs = 1.0 / fr.stribeck_velocity_m_per_s
    args = (fr.coulomb_N, fr.static_N, inv_vs, fr.bristle_stiffness_N_per_m, fr.bristle_damping_N_s_per_m,
            fr.viscous_N_s_per_m)
    h, w, amp = 2e-5, 2 * math.pi * 0.25, 0.05
    z, vs, fs = 0.0, [], []
    for k in range(int(8.0 / h)):  # two cycles of v = amp sin(w t), bristle state by RK4
        t = k * h

        def dz(tt, zz):
            return lugre(amp * math.sin(w * tt), zz, *args)[1]

        k1 = dz(t, z)
        k2 = dz(t + h / 2, z + h / 2 * k1)
        k3 = dz(t + h / 2, z + h / 2 * k2)
        k4 = dz(t + h, z + h * k3)
        z += h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        if t >= 4.0:
            v = amp * math.sin(w * (t + h))
            vs.append(v)
            fs.append(lugre(v, z, *args)[0])
    v, f = np.array(vs), np.array(fs)
    dv = np.gradient(v)
    # Coulomb-like at speed: close to the steady Stribeck curve, far below the breakaway level
    fast = np.argmax(v)
    assert f[fast] == pytest.approx(stribeck_N(v[fast], fr.coulomb_N, fr.static_N, inv_vs)
                                    + fr.viscous_N_s_per_m * v[fast], rel=0.05)
    # hysteresis: at the same velocity the friction differs between accelerating and decelerating
    sel = np.abs(v - 0.005) < 2e-4
    acc, dec = f[sel & (dv > 0)].mean(), f[sel & (dv < 0)].mean()
    print(f"friction at +5 mm/s: accelerating {acc:.1f} N, decelerating {dec:.1f} N")
    assert abs(acc - dec) > 20.0  # the bristle state lags the velocity
    # breakaway peak above Coulomb, reached softly (no jump between 20 us samples; a finite rise)
    assert f.max() > fr.coulomb_N + 0.5 * (fr.static_N - fr.coulomb_N)
    assert np.abs(np.diff(f)).max() < 1.0
    k_peak = int(np.argmax(f[: len(f) // 2]))
    k_zero = int(np.argmax((v[:-1] <= 0) & (v[1:] > 0)))
    assert (k_peak - k_zero) * h > 1e-3  # the peak is not at zero velocity: pre-sliding first



def test_oil_spring_mode_near_its_natural_frequency_and_damped(params):
    """The oil-spring (hydraulic) mode of the linearised plant at mid-stroke and 0.1 m/s: at the
    frequency the oil springs and the mass give, and damped by the flow-pressure coefficient K_c that
    also sets the deadband (zeta_h ~ K_c / A sqrt(beta M / V)); the bleed-free plant rings."""
    plant = AxisPlant(params, seed=1)
    wn_Hz = plant.hydraulic_natural_frequency_rad_s(0.15) / (2 * math.pi)

    def mode(p):
        ev = np.linalg.eigvals(linearise(p, 0.15, 0.1).a)
        e = min((e for e in ev if e.imag > 0), key=lambda e: abs(abs(e) / (2 * math.pi) - wn_Hz))
        return abs(e) / (2 * math.pi), -e.real / abs(e)

    f_Hz, zeta = mode(params)
    _, zeta_tight = mode(load_plant_params(None, ["leakage.cross_port_m3_per_s_per_Pa=0",
                                                  "leakage.valve_null_m3_per_s_per_Pa=0"]))
    print(f"oil-spring mode {f_Hz:.0f} Hz (computed natural frequency {wn_Hz:.0f} Hz), zeta_h {zeta:.2f}; "
          f"without the leakage paths {zeta_tight:.3f}")
    assert 50.0 < wn_Hz < 150.0
    assert f_Hz == pytest.approx(wn_Hz, rel=0.15)
    assert 0.2 < zeta < 0.7
    assert zeta_tight < 0.5 * zeta
