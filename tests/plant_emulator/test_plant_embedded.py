"""The embedded (lockstep) HAL backend's lifecycle and data."""

from __future__ import annotations

import pytest

import hal
from hal.errors import HalConfigError, HalStateError
from hal.sample import ValveCommand
from plant_emulator.embedded import EmbeddedBackend


def _backend(**options) -> EmbeddedBackend:
    return hal.create("embedded", ["shoulder", "elbow"], {"seed": 100, **options}, 0.001)


def test_registered_by_name():
    assert hal.backend_class("embedded") is EmbeddedBackend
    assert EmbeddedBackend.lockstep is True and EmbeddedBackend.name == "embedded"


def test_lifecycle():
    b = _backend()
    with pytest.raises(HalStateError):
        b.read()
    with pytest.raises(HalStateError):
        b.write([ValveCommand("shoulder"), ValveCommand("elbow")])
    b.open()
    samples = b.read()
    assert [s.axis for s in samples] == ["shoulder", "elbow"]
    assert all(s.seq == 0 and s.t_s == 0.0 and s.valid for s in samples)
    first = samples[0]
    for k in range(1, 51):
        b.write([ValveCommand("shoulder", 0.010), ValveCommand("elbow", -0.010)])
        samples = b.read()
        assert samples[0] is first  # preallocated, updated in place
        assert samples[0].seq == k and samples[0].t_s == pytest.approx(k * 1e-3)
    sh, el = b.plants
    assert sh.position_m > 0.15 + 1e-4 and el.position_m < 0.15 - 1e-4  # positive current extends
    b.close()
    b.close()  # idempotent
    with pytest.raises(HalStateError):
        b.read()


def test_samples_carry_raw_and_si_consistently():
    with _backend(initial_position_m={"shoulder": 0.1, "elbow": 0.2}) as b:
        for _ in range(20):
            b.write([ValveCommand("shoulder", 0.005), ValveCommand("elbow", 0.0)])
        for s, plant in zip(b.read(), b.plants, strict=True):
            cal = b.calibration(s.axis)
            assert cal is plant.calibration
            assert s.position_counts == cal.position_counts(plant.position_m)
            assert s.position_m == cal.position_m(s.position_counts)
            assert s.p_head_Pa == cal.pressure_Pa(s.p_head_counts)
            assert s.p_rod_Pa == cal.pressure_Pa(s.p_rod_counts)
            assert abs(s.p_head_Pa - plant.p_head_filtered_Pa) < 5 * cal.pressure_full_scale_Pa / 4095
        assert b.read()[1].position_m == pytest.approx(0.2, abs=25e-6)


def test_axes_use_different_seeds():
    with _backend() as b:
        a, c = b.plants
        assert (a.seed, c.seed) == (100, 101)
        assert (a.friction_variation.coulomb_N, a.friction_variation.static_N) != (
            c.friction_variation.coulomb_N, c.friction_variation.static_N)


def test_safe_holds_zero_current_until_next_write():
    with _backend(plant_set=["valve.hysteresis_fraction=0"]) as b:
        for _ in range(30):
            b.write([ValveCommand("shoulder", 0.02), ValveCommand("elbow", 0.02)])
        b.safe()
        for _ in range(200):
            b.tick()
        assert all(p.current_A == 0.0 for p in b.plants)
        assert all(abs(p.spool) < 0.04 for p in b.plants)  # spool back inside its overlap
        b.write([ValveCommand("shoulder", 0.01), ValveCommand("elbow", 0.0)])
        assert b.plants[0].current_A == 0.01


def test_options_validated():
    with pytest.raises(HalConfigError, match="hal.options.sede: unknown option"):
        _backend(sede=3)
    with pytest.raises(HalConfigError, match="friction.colomb_N"):
        _backend(plant_set=["friction.colomb_N=3"]).open()
    with pytest.raises(HalConfigError, match="outside the stroke"):
        _backend(initial_position_m=2.0).open()
