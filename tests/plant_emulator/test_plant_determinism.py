"""Same seed -> bit-identical trajectories and measurements; different seed -> different friction."""

from __future__ import annotations

import math

from plant_emulator.model import AxisPlant
from plant_emulator.params import load_plant_params


def _run(seed: int, n: int = 1500) -> tuple[list[tuple], list[tuple[float, float]], int]:
    plant = AxisPlant(load_plant_params(), seed=seed)
    traj, draws = [], []
    for k in range(n):
        plant.step(0.012 * math.sin(2 * math.pi * 4.0 * k * 1e-3))  # reverses 12 times
        m = plant.measure()
        traj.append((*plant.state, m.position_counts, m.p_head_counts, m.p_rod_counts))
        fv = plant.friction_variation
        if not draws or draws[-1] != (fv.coulomb_N, fv.static_N):
            draws.append((fv.coulomb_N, fv.static_N))
    return traj, draws, plant.friction_variation.reversals


def test_same_seed_identical():
    a, da, ra = _run(11)
    b, db, rb = _run(11)
    assert a == b
    assert da == db
    assert ra == rb and ra >= 8


def test_different_seed_different_friction_variation():
    a, da, _ = _run(11)
    b, db, _ = _run(12)
    assert len(da) >= 8 and len(db) >= 8
    assert da != db
    assert a != b
    fc = [d[0] for d in da]
    assert max(fc) - min(fc) > 1.0  # really varies from stroke to stroke
    assert all(100.0 < c < 200.0 for c in fc)  # around the nominal 150 N (4 % spread, 3-sigma cap)


def test_measurement_does_not_perturb_friction_stream():
    p = load_plant_params()
    a, b = AxisPlant(p, seed=5), AxisPlant(p, seed=5)
    for k in range(800):
        i = 0.012 * math.sin(2 * math.pi * 4.0 * k * 1e-3)
        a.step(i)
        b.step(i)
        a.measure()  # only a is sampled
    assert a.state == b.state
