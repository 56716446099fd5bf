"""Full rated current into each end stop: the fixed-step integrator stays stable and physical."""

from __future__ import annotations

import math

import pytest

from plant_emulator.model import AxisPlant
from plant_emulator.params import load_plant_params
from plant_emulator.valve import null_leakage_split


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
            # stalled: the open valve's inflow only feeds the leakage paths, so the head pressure sits
            # where they balance (at supply only when nothing leaks: test below)
            q_in = p.valve.flow_coefficient_m3_per_s_per_sqrtPa * math.sqrt(
                max(p.oil.supply_pressure_Pa - plant.p_head_Pa, 0.0))
            lk, ps, ph = p.leakage, p.oil.supply_pressure_Pa, plant.p_head_Pa
            c2 = 2.0 * lk.valve_null_m3_per_s_per_Pa
            phi = null_leakage_split(plant.head_area_m2, plant.rod_side_area_m2, ps, 0.0, True,
                                     lk.cross_port_m3_per_s_per_Pa / c2)
            q_out = lk.cross_port_m3_per_s_per_Pa * (ph - plant.p_rod_Pa) + c2 * (ph - phi * ps)
            assert q_in == pytest.approx(q_out, rel=0.02)
            assert plant.p_head_Pa > 0.5 * p.oil.supply_pressure_Pa
    assert plant.position_m == pytest.approx(0.0, abs=1e-4)
    assert -1e-3 < lo and hi < L + 1e-3  # stiff stops: sub-millimetre penetration
    assert pmin >= p.oil.cavitation_floor_Pa
    assert pmax <= p.oil.relief_pressure_Pa


def test_stall_pressure_is_supply_when_nothing_leaks():
    p = load_plant_params(None, ["leakage.cross_port_m3_per_s_per_Pa=0", "leakage.valve_null_m3_per_s_per_Pa=0"])
    plant = AxisPlant(p, seed=2)
    for _ in range(1500):
        plant.step(p.valve.rated_current_A)
    assert plant.position_m == pytest.approx(p.cylinder.stroke_m, abs=1e-4)
    assert plant.p_head_Pa == pytest.approx(p.oil.supply_pressure_Pa, rel=0.02)
