"""Full rated current into each end stop: the fixed-step integrator stays stable and physical."""

from __future__ import annotations

import math

import pytest

from plant_emulator.model import AxisPlant
from plant_emulator.params import load_plant_params


@pytest.mark.parametrize("substeps", [5, 8])
def test_rated_current_into_both_end_stops(substeps):
    p = load_plant_params(None, [f"integration.substeps_per_sample={substeps}"])
    plant = AxisPlant(p, seed=2)
    L = p.cylinder.stroke_m
    lo, hi = math.inf, -math.inf
    pmin, pmax = math.inf, -math.inf
    for k in range(3000):
        i = p.valve.rated_current_A if k < 1500 else -p.valve.rated_current_A
        plant.step(i)
        assert all(math.isfinite(s) for s in plant.state)
        lo, hi = min(lo, plant.position_m), max(hi, plant.position_m)
        pmin = min(pmin, plant.p_head_Pa, plant.p_rod_Pa)
        pmax = max(pmax, plant.p_head_Pa, plant.p_rod_Pa)
        if k == 1499:
            assert plant.position_m == pytest.approx(L, abs=1e-4)  # resting on the stop
            assert abs(plant.velocity_m_per_s) < 1e-3
            assert plant.end_stop_force_N < 0.0
            assert plant.p_head_Pa == pytest.approx(p.oil.supply_pressure_Pa, rel=0.02)
    assert plant.position_m == pytest.approx(0.0, abs=1e-4)
    assert -1e-3 < lo and hi < L + 1e-3  # stiff stops: sub-millimetre penetration
    assert pmin >= p.oil.cavitation_floor_Pa
    assert pmax <= p.oil.relief_pressure_Pa
