"""The plant shows what the paper reports about the plant (section II and its figures), qualitatively:

1. quasi-static open-loop test (2.5 mA sinusoid, 100 s period): stick, a deadband of ~2 mA, travel
   within the stroke from mid-stroke;
2. friction-velocity curve: Coulomb-like with hysteresis and a soft stick-to-slip transition;
3. dynamic friction in fast motion well below the breakaway level;
4. a P controller (10 mA/mm) on a slow sinusoid lags and dwells (flat peaks) at the reversals;
5. a real hydraulic resonance near the computed oil-spring natural frequency.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from plant_emulator.friction import lugre, stribeck_N
from plant_emulator.model import AxisPlant
from plant_emulator.params import load_plant_params


@pytest.fixture(scope="module")
def params():
    return load_plant_params()


@pytest.fixture(scope="module")
def quasistatic(params):
    """The paper's quasi-static test: open loop, i = 2.5 mA sin(2 pi t / 100 s), from mid-stroke."""
    plant = AxisPlant(params, seed=1)
    t, i, x, f = [], [], [], []
    for k in range(100_000):
        tk = k * 1e-3
        ik = 0.0025 * math.sin(2 * math.pi * tk / 100.0)
        plant.step(ik)
        t.append(tk + 1e-3)
        i.append(ik)
        x.append(plant.position_m)
        f.append(plant.friction_N)
    return np.array(t), np.array(i), np.array(x), np.array(f), params.initial_position_m


@pytest.mark.slow
def test_quasistatic_deadband_stick_and_travel(quasistatic, params):
    t, i, x, _, x0 = quasistatic
    dx = np.abs(x - x0)
    below = t < 100.0 * math.asin(1.5 / 2.5) / (2 * math.pi)  # until |i| first reaches 1.5 mA
    assert dx[below].max() < 0.1e-3  # only pre-sliding of the seals, no motion
    k_move = int(np.argmax(dx > 0.5e-3))
    threshold_mA = i[k_move] * 1e3
    print(f"quasi-static test: motion starts at {threshold_mA:.2f} mA (t = {t[k_move]:.1f} s); "
          f"travel {x.min() * 1e3:.1f} .. {x.max() * 1e3:.1f} mm")
    assert 1.5 < threshold_mA < 2.5
    # across the zero crossing of the current (|i| < 0.47 mA; the torque-motor play keeps the spool
    # open a little longer on the falling side): the rod sticks
    window = (t > 47.0) & (t < 53.0)
    assert np.ptp(x[window]) < 0.1e-3
    # it does move, both ways, and stays inside the stroke
    assert x.max() - x0 > 0.02 and x0 - x[t > 50.0].min() > 0.02 + (x0 - x[t > 50.0].max())
    assert 0.005 < x.min() and x.max() < params.cylinder.stroke_m - 0.005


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


@pytest.mark.slow
def test_dynamic_friction_well_below_breakaway(quasistatic, params):
    breakaway_N = np.abs(quasistatic[3]).max()
    plant = AxisPlant(params, seed=1, initial_position_m=0.02)
    for _ in range(300):
        plant.step(0.016)
    v, f = plant.velocity_m_per_s, plant.friction_N
    print(f"breakaway {breakaway_N:.0f} N (quasi-static), friction at {v:.3f} m/s: {f:.0f} N "
          f"({100 * f / breakaway_N:.0f} %)")
    assert 0.15 < v < 0.3
    assert abs(plant.acceleration_m_per_s2) < 5.0  # steady
    assert f < 0.6 * breakaway_N


def test_p_controller_lags_and_dwells_at_reversals(params):
    plant = AxisPlant(params, seed=1)
    kp, f_Hz, amp, x0 = 10.0, 0.5, 0.02, plant.position_m  # 10 A/m = 10 mA/mm
    xd, x = [], []
    for k in range(6000):
        t = k * 1e-3
        xdk = x0 + amp * math.sin(2 * math.pi * f_Hz * t)
        xm = plant.calibration.position_m(plant.measure().position_counts)
        plant.step(max(-0.0357, min(0.0357, kp * (xdk - xm))))
        xd.append(xdk)
        x.append(plant.position_m)
    xd, x = np.array(xd[2000:]), np.array(x[2000:])
    v = np.gradient(x, 1e-3)
    vd = np.gradient(xd, 1e-3)
    dwell = np.count_nonzero(np.abs(v) < 1e-3) / 4  # four reversals in 4 s
    dwell_ideal = np.count_nonzero(np.abs(vd) < 1e-3) / 4
    lags = list(range(80))
    rms = [np.sqrt(np.mean((x[80:] - xd[80 - L:len(xd) - L]) ** 2)) for L in lags]
    lag_ms = lags[int(np.argmin(rms))]
    print(f"P 10 A/m on 0.5 Hz, 20 mm: lag {lag_ms} ms, dwell at reversals {dwell:.0f} ms "
          f"(the reference's {dwell_ideal:.0f} ms), error {np.sqrt(np.mean((x - xd) ** 2)) * 1e3:.2f} mm RMS")
    assert lag_ms >= 5
    assert dwell > 3 * dwell_ideal
    assert np.abs(x - xd).max() < 3e-3  # it tracks: stable, bounded error


def test_hydraulic_resonance_rings_near_computed_frequency(params):
    plant = AxisPlant(params, seed=1, initial_position_m=0.05)
    for _ in range(200):
        plant.step(0.008)
    acc = []
    for _ in range(150):
        plant.step(0.016)
        acc.append(plant.acceleration_m_per_s2)
    a = np.array(acc[3:]) - np.mean(acc[3:])
    n = 8 * len(a)
    spec = np.abs(np.fft.rfft(a * np.hanning(len(a)), n))
    peak_Hz = np.fft.rfftfreq(n, 1e-3)[int(np.argmax(spec))]
    wn_Hz = plant.hydraulic_natural_frequency_rad_s(plant.position_m) / (2 * math.pi)
    print(f"acceleration rings at {peak_Hz:.0f} Hz; oil-spring natural frequency there {wn_Hz:.0f} Hz")
    assert 50.0 < wn_Hz < 150.0
    assert abs(peak_Hz - wn_Hz) < 0.25 * wn_Hz
