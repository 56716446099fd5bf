"""The robustness variants (plant_emulator.variants): valid plants, each the change it names."""

from __future__ import annotations

import pytest

import hal
from plant_emulator.params import load_plant_params
from plant_emulator.variants import robustness_variants

NOMINAL = load_plant_params()
VARIANTS = {v.name: v for v in robustness_variants(NOMINAL)}


def test_the_variants_are_reachable_through_the_plant_model_face():
    assert [v.name for v in hal.plant_model().robustness_variants(NOMINAL)] == list(VARIANTS)


@pytest.mark.parametrize("name", list(VARIANTS))
def test_every_variant_loads_as_a_valid_plant(name):
    v = VARIANTS[name]
    p = load_plant_params(None, list(v.plant_set))
    assert v.source
    assert (p == NOMINAL) == (name == "nominal")


def test_each_variant_changes_what_it_names():
    def load(name):
        return load_plant_params(None, list(VARIANTS[name].plant_set))

    m = NOMINAL.load.moving_mass_kg
    assert load("payload_light").load.moving_mass_kg == pytest.approx(0.5 * m)
    assert load("payload_heavy").load.moving_mass_kg == pytest.approx(1.5 * m)
    assert load("seals_new").friction.static_N == pytest.approx(2 * NOMINAL.friction.static_N)
    worn = load("seals_worn")
    assert worn.friction.coulomb_N == pytest.approx(0.5 * NOMINAL.friction.coulomb_N)
    assert worn.leakage.cross_port_m3_per_s_per_Pa == pytest.approx(2 * NOMINAL.leakage.cross_port_m3_per_s_per_Pa)
    assert load("supply_low").oil.supply_pressure_Pa == pytest.approx(0.8 * NOMINAL.oil.supply_pressure_Pa)
    cold, hot = load("oil_20C"), load("oil_60C")
    # colder oil: stiffer, more viscous (less laminar leakage, more viscous friction); warmer the reverse
    assert cold.oil.bulk_modulus_Pa > NOMINAL.oil.bulk_modulus_Pa > hot.oil.bulk_modulus_Pa
    assert (cold.leakage.valve_null_m3_per_s_per_Pa < NOMINAL.leakage.valve_null_m3_per_s_per_Pa
            < hot.leakage.valve_null_m3_per_s_per_Pa)
    assert cold.friction.viscous_N_s_per_m > NOMINAL.friction.viscous_N_s_per_m > hot.friction.viscous_N_s_per_m
