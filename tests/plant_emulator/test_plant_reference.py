"""The fixed-step RK4 integrator against a stiff reference solver (scipy Radau, rtol 1e-8).

Both integrate the same right-hand side (``AxisPlant.derivatives``), interval by interval over the
1 ms zero-order-hold samples; the play and friction-variation updates happen at sample boundaries, so
the reference is stepped in lockstep with a twin plant to share them.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from plant_emulator.model import AxisPlant
from plant_emulator.params import load_plant_params

DT = 1e-3
ATOL = np.array([1e-10, 1e-8, 1.0, 1.0, 1e-9, 1e-6, 1e-12, 1.0, 1.0])


def _reference_step(ref: AxisPlant, current_A: float) -> None:
    """Advance the twin ``ref`` one sample with solve_ivp instead of RK4 (same boundary updates)."""
    ref.hold_current(current_A)
    sol = solve_ivp(ref.derivatives, (ref.time_s, ref.time_s + DT), np.array(ref.state), method="Radau",
                    rtol=1e-8, atol=ATOL, args=(current_A,))
    assert sol.success, sol.message
    ref.set_state(sol.y[:, -1])
    ref.finish_sample(DT)


def _assert_unconstrained(plant: AxisPlant) -> None:
    """The sub-step pressure projection is inactive, so both integrate the very same ODE."""
    oil = plant.params.oil
    assert oil.cavitation_floor_Pa < min(plant.p_head_Pa, plant.p_rod_Pa)
    assert max(plant.p_head_Pa, plant.p_rod_Pa) < oil.relief_pressure_Pa


def _open_loop_current(t: float) -> float:
    steps = (0.008, -0.010, 0.006, -0.004)
    if t < 1.2:
        return steps[int(t / 0.3)]
    return 0.009 * math.sin(2 * math.pi * 2.0 * (t - 1.2))  # well above the ~2 mA deadband


def _rms_um(a: list[float], b: list[float]) -> float:
    d = np.asarray(a) - np.asarray(b)
    return float(np.sqrt(np.mean(d * d)) * 1e6)


@pytest.mark.slow
def test_open_loop_matches_stiff_reference():
    params = load_plant_params()
    fixed, ref = AxisPlant(params, seed=7), AxisPlant(params, seed=7)
    xf, xr = [], []
    for k in range(2000):
        i = _open_loop_current(k * DT)
        fixed.step(i, DT)
        _reference_step(ref, i)
        xf.append(fixed.position_m)
        xr.append(ref.position_m)
        _assert_unconstrained(fixed)
    rms = _rms_um(xf, xr)
    travel = max(xf) - min(xf)
    print(f"open-loop 2 s: RMS position deviation RK4 vs Radau = {rms:.4f} um (travel {travel * 1e3:.1f} mm)")
    assert travel > 0.01  # the profile really moves the axis
    assert rms < 1.0


@pytest.mark.slow
def test_closed_loop_matches_stiff_reference():
    params = load_plant_params()
    fixed, ref = AxisPlant(params, seed=7), AxisPlant(params, seed=7)
    kp = 10.0  # A/m = 10 mA/mm, on the ZOH true position of each integrator
    x0 = fixed.position_m
    xf, xr = [], []
    for k in range(2000):
        t = k * DT
        xd = x0 + 0.02 * math.sin(2 * math.pi * 1.0 * t) + (0.01 if t > 1.5 else 0.0)
        fixed.step(kp * (xd - fixed.position_m), DT)
        _reference_step(ref, kp * (xd - ref.position_m))
        xf.append(fixed.position_m)
        xr.append(ref.position_m)
        _assert_unconstrained(fixed)
    rms = _rms_um(xf, xr)
    print(f"closed-loop 2 s (P, 10 A/m): RMS position deviation RK4 vs Radau = {rms:.4f} um")
    assert max(xf) - min(xf) > 0.02
    assert rms < 1.0
