"""Robustness variants: plants that differ from the nominal one the way real machines of one design do.

Each variant is a list of ``plant_set`` overrides (dotted name = value, SI), computed from the nominal
parameters so it follows any recalibration. A law "certified on every variant" is certified with the
gains unchanged on each of these plants (the daemon's config, its mass and areas, stays nominal: the
controller does not know the machine changed). The ranges are engineering practice, not fitted to
anything; each variant says where its range comes from. Oil temperature: the nominal plant is warm
ISO VG 46 mineral oil at 40 C (46 mm^2/s); the variants span 20-60 C, the usual operating window of
an industrial power unit with a cooler.
"""

from __future__ import annotations

from dataclasses import dataclass

from plant_emulator.params import PlantParams

# ISO VG 46 (viscosity index ~100): kinematic viscosity ~130 mm^2/s at 20 C, 46 at 40 C, ~21 at 60 C.
VISCOSITY_RATIO_20C = 130.0 / 46.0
VISCOSITY_RATIO_60C = 21.0 / 46.0
# Mineral oil's bulk modulus falls ~0.2-0.3 %/K; the effective value (hoses, entrained air) with it:
# +-8 % over +-20 K about the nominal.
BULK_RATIO_20C = 1.08
BULK_RATIO_60C = 0.92


@dataclass(frozen=True, slots=True)
class PlantVariant:
    name: str
    plant_set: tuple[str, ...]  # overrides on top of the nominal plant (and the config's own plant_set)
    source: str  # where the range comes from


def _leakage(p: PlantParams, factor: float) -> list[str]:
    """Both laminar leakage paths scaled together: laminar flow goes as 1/viscosity, and wear opens the
    valve's lands and the piston's bleed alike. (Scaling them together also keeps the commissioning
    null adjustment possible: the cross-port path must stay within ~4.8 x the valve's null leakage.)"""
    lk = p.leakage
    return [f"leakage.valve_null_m3_per_s_per_Pa={lk.valve_null_m3_per_s_per_Pa * factor!r}",
            f"leakage.cross_port_m3_per_s_per_Pa={lk.cross_port_m3_per_s_per_Pa * factor!r}"]


def _friction(p: PlantParams, factor: float) -> list[str]:
    f = p.friction
    return [f"friction.coulomb_N={f.coulomb_N * factor!r}", f"friction.static_N={f.static_N * factor!r}",
            f"friction.viscous_N_s_per_m={f.viscous_N_s_per_m * factor!r}"]


def robustness_variants(p: PlantParams) -> list[PlantVariant]:
    """The nominal plant first, then one variant per way a machine differs (single factors)."""
    m = p.load.moving_mass_kg
    ps = p.oil.supply_pressure_Pa
    beta = p.oil.bulk_modulus_Pa
    visc = p.friction.viscous_N_s_per_m
    return [
        PlantVariant("nominal", (), "config/plant.toml"),
        PlantVariant("payload_light", (f"load.moving_mass_kg={0.5 * m!r}",),
                     "-50 % moving mass: a lighter blade assembly; servo axes are checked over +-50 % of "
                     "the nominal inertia"),
        PlantVariant("payload_heavy", (f"load.moving_mass_kg={1.5 * m!r}",),
                     "+50 % moving mass: a heavier blade assembly, fish debris on the carriage"),
        PlantVariant("seals_new", tuple(_friction(p, 2.0)),
                     "friction x2: new (not run-in) seals and cold, stiff grease on the guideways"),
        PlantVariant("seals_worn", tuple(_friction(p, 0.5) + _leakage(p, 2.0)),
                     "friction x0.5 and leakage x2: worn piston and rod seals, a worn spool"),
        PlantVariant("supply_low", (f"oil.supply_pressure_Pa={0.8 * ps!r}",),
                     "supply -20 %: a worn pump or a low compensator setting (a power unit's usual tolerance)"),
        PlantVariant("oil_20C", tuple([f"oil.bulk_modulus_Pa={BULK_RATIO_20C * beta!r}",
                                       f"friction.viscous_N_s_per_m={VISCOSITY_RATIO_20C * visc!r}"]
                                      + _leakage(p, 1.0 / VISCOSITY_RATIO_20C)),
                     "oil at 20 C (cold start): viscosity x2.8 (laminar leakage /2.8, viscous friction x2.8), "
                     "bulk modulus +8 %"),
        PlantVariant("oil_60C", tuple([f"oil.bulk_modulus_Pa={BULK_RATIO_60C * beta!r}",
                                       f"friction.viscous_N_s_per_m={VISCOSITY_RATIO_60C * visc!r}"]
                                      + _leakage(p, 1.0 / VISCOSITY_RATIO_60C)),
                     "oil at 60 C (hot day, cooler at its limit): viscosity x0.46 (laminar leakage x2.2, "
                     "viscous friction x0.46), bulk modulus -8 %"),
    ]


__all__ = ["PlantVariant", "robustness_variants"]
