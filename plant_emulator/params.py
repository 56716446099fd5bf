"""Plant parameters: a pydantic v2 model tree loaded from ``config/plant.toml``.

SI units everywhere, the unit in every name. Every model forbids unknown keys, so a misspelled key in
the TOML file or in a ``--plant-set`` override is an error that names the key. Validation errors are
re-raised as ``PlantConfigError`` whose message lists each offending field by its dotted path.

The plant's parameters are the *truth* of the emulated machine; the daemon never reads them (it has its
own config), so nothing here is shaped by any controller.
"""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from plant_emulator.valve import null_leakage_split

CONFIG_DIR_ENV = "HYDROTRACK_CONFIG_DIR"
PLANT_CONFIG_NAME = "plant.toml"


class PlantConfigError(ValueError):
    """The plant configuration is unreadable, misspelled or non-physical."""


class _Section(BaseModel):
    # No plant value means anything at infinity, and one NaN would turn every state NaN.
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True, allow_inf_nan=False)


class ValveParams(_Section):
    """Two-stage servovalve: torque motor, spool (2nd order), four matched critical-centre orifices."""

    rated_current_A: float = Field(gt=0, le=1.0)
    rated_flow_m3_per_s: float = Field(gt=0)
    rated_pressure_drop_Pa: float = Field(gt=0)  # total drop over both metering lands at rated flow
    spool_natural_frequency_Hz: float = Field(gt=0, le=1000.0)
    spool_damping_ratio: float = Field(gt=0, le=5.0)
    hysteresis_fraction: float = Field(ge=0, lt=0.5)  # half-width of the torque-motor play, of rated current
    lap_fraction: float = Field(ge=0, lt=0.5)  # spool overlap, of full spool stroke
    laminar_transition_Pa: float = Field(gt=0)  # orifice: laminar (linear) below, turbulent (sqrt) above

    @property
    def spool_natural_frequency_rad_s(self) -> float:
        return 2.0 * math.pi * self.spool_natural_frequency_Hz

    @property
    def flow_coefficient_m3_per_s_per_sqrtPa(self) -> float:
        """K of eqs. 2-3 (per metering land, at full opening)."""
        return self.rated_flow_m3_per_s / math.sqrt(0.5 * self.rated_pressure_drop_Pa)


class CylinderParams(_Section):
    bore_diameter_m: float = Field(gt=0, le=1.0)
    rod_diameter_m: float = Field(gt=0, le=1.0)
    stroke_m: float = Field(gt=0, le=10.0)
    dead_volume_head_m3: float = Field(gt=0)  # hose + port + cushion volume at x = 0
    dead_volume_rod_m3: float = Field(gt=0)  # the same on the rod side at x = L

    @model_validator(mode="after")
    def _rod_fits(self) -> CylinderParams:
        if self.rod_diameter_m >= self.bore_diameter_m:
            raise ValueError(
                f"rod_diameter_m ({self.rod_diameter_m}) must be smaller than bore_diameter_m "
                f"({self.bore_diameter_m})"
            )
        return self

    @property
    def head_area_m2(self) -> float:
        return math.pi / 4.0 * self.bore_diameter_m**2

    @property
    def rod_side_area_m2(self) -> float:
        return math.pi / 4.0 * (self.bore_diameter_m**2 - self.rod_diameter_m**2)


class LoadParams(_Section):
    moving_mass_kg: float = Field(gt=0, le=1e4)


class OilParams(_Section):
    bulk_modulus_Pa: float = Field(gt=1e7, le=2.5e9)  # effective, including hoses and entrained air
    supply_pressure_Pa: float = Field(gt=0, le=50e6)
    tank_pressure_Pa: float = Field(ge=0)
    cavitation_floor_Pa: float = Field(ge=0)
    relief_pressure_Pa: float = Field(gt=0)  # cross-port relief: chamber pressures never exceed this

    @model_validator(mode="after")
    def _ordered(self) -> OilParams:
        o = self
        if not o.cavitation_floor_Pa <= o.tank_pressure_Pa < o.supply_pressure_Pa < o.relief_pressure_Pa:
            raise ValueError(
                "need cavitation_floor_Pa <= tank_pressure_Pa < supply_pressure_Pa < relief_pressure_Pa, got "
                f"{self.cavitation_floor_Pa} / {self.tank_pressure_Pa} / {self.supply_pressure_Pa} / "
                f"{self.relief_pressure_Pa}"
            )
        return self


class LeakageParams(_Section):
    valve_null_m3_per_s_per_Pa: float = Field(ge=0)  # laminar leakage of the overlapped lands, per port
    cross_port_m3_per_s_per_Pa: float = Field(ge=0)  # piston seal, Q_leak = C (p_h - p_r)
    null_bias_adjusted: bool = True  # null adjusted at commissioning so the axis holds at zero current


class FrictionParams(_Section):
    """LuGre (Canudas de Wit et al. 1995) with seeded cycle-to-cycle variation of Fc and Fs."""

    coulomb_N: float = Field(gt=0)
    static_N: float = Field(gt=0)
    stribeck_velocity_m_per_s: float = Field(gt=0)
    viscous_N_s_per_m: float = Field(ge=0)
    bristle_stiffness_N_per_m: float = Field(gt=0)
    bristle_damping_N_s_per_m: float = Field(ge=0)
    variation_fraction: float = Field(ge=0, lt=0.3)  # 1-sigma relative spread of Fc, Fs per stroke
    reversal_velocity_m_per_s: float = Field(gt=0)  # |v| beyond which a new direction of motion counts

    @model_validator(mode="after")
    def _static_above_coulomb(self) -> FrictionParams:
        if self.static_N < self.coulomb_N:
            raise ValueError(f"static_N ({self.static_N}) must be >= coulomb_N ({self.coulomb_N})")
        return self


class EndStopParams(_Section):
    stiffness_N_per_m: float = Field(gt=0)
    damping_N_s_per_m: float = Field(ge=0)


class SensorParams(_Section):
    position_resolution_m: float = Field(gt=0, le=1e-2)
    pressure_full_scale_Pa: float = Field(gt=0)
    pressure_span_counts: int = Field(gt=0)
    pressure_filter_cutoff_Hz: float = Field(gt=0)
    pressure_noise_counts: float = Field(ge=0, le=100.0)  # 1-sigma, at the transducer, in ADC counts
    sample_period_s: float = Field(gt=0, le=0.1)


class IntegrationParams(_Section):
    substeps_per_sample: int = Field(ge=1, le=1000)


class PlantParams(_Section):
    valve: ValveParams
    cylinder: CylinderParams
    load: LoadParams
    oil: OilParams
    leakage: LeakageParams
    friction: FrictionParams
    end_stops: EndStopParams
    sensors: SensorParams
    integration: IntegrationParams
    seed: int = Field(ge=0)
    initial_position_m: float

    @model_validator(mode="after")
    def _inside_stroke(self) -> PlantParams:
        if not 0.0 <= self.initial_position_m <= self.cylinder.stroke_m:
            raise ValueError(
                f"initial_position_m ({self.initial_position_m}) must lie within the stroke "
                f"[0, {self.cylinder.stroke_m}]"
            )
        lk, o = self.leakage, self.oil
        if lk.null_bias_adjusted and lk.valve_null_m3_per_s_per_Pa > 0.0:
            c2 = 2.0 * lk.valve_null_m3_per_s_per_Pa
            phi = null_leakage_split(self.cylinder.head_area_m2, self.cylinder.rod_side_area_m2,
                                     o.supply_pressure_Pa, o.tank_pressure_Pa, True,
                                     lk.cross_port_m3_per_s_per_Pa / c2)
            if not 0.0 <= phi <= 1.0:
                raise ValueError(
                    f"leakage.cross_port_m3_per_s_per_Pa ({lk.cross_port_m3_per_s_per_Pa}) is too large against "
                    f"leakage.valve_null_m3_per_s_per_Pa ({lk.valve_null_m3_per_s_per_Pa}) for the null "
                    f"adjustment (null_bias_adjusted) to hold the axis at zero current: the head port's "
                    f"leakage share from supply would be {phi:.2f}, outside 0..1"
                )
        if self.sensors.pressure_full_scale_Pa < self.oil.supply_pressure_Pa:
            raise ValueError(
                f"sensors.pressure_full_scale_Pa ({self.sensors.pressure_full_scale_Pa}) is below "
                f"oil.supply_pressure_Pa ({self.oil.supply_pressure_Pa})"
            )
        return self


def packaged_data_dir() -> Path:
    """The packaged ``config/`` directory (the package ``hydrotrack_config``, see setup.py), found the
    same way in a checkout, an editable install and a wheel. The emulator has its own few lines for
    this rather than the daemon's ``daemon.config_locate``: the emulator never imports the daemon."""
    import importlib.resources

    try:
        return Path(str(importlib.resources.files("hydrotrack_config")))
    except ModuleNotFoundError:  # a bare checkout on PYTHONPATH, never installed
        return Path(__file__).resolve().parents[1] / "config"


def default_plant_config_path() -> Path:
    """``$HYDROTRACK_CONFIG_DIR/plant.toml`` if set, else the packaged ``plant.toml``."""
    env = os.environ.get(CONFIG_DIR_ENV)
    return (Path(env) if env else packaged_data_dir()) / PLANT_CONFIG_NAME


def format_validation_error(err: ValidationError, source: str) -> str:
    lines = [f"invalid plant parameters ({source}):"]
    for e in err.errors():
        path = ".".join(str(p) for p in e["loc"]) or "<root>"
        msg = e["msg"]
        if e["type"] == "extra_forbidden":
            msg = "unknown key (misspelled?)"
        lines.append(f"  {path}: {msg} (got {e.get('input')!r})")
    return "\n".join(lines)


def params_from_mapping(
    data: dict[str, Any], overrides: Sequence[str] = (), source: str = "<mapping>"
) -> PlantParams:
    from plant_emulator.overrides import OverrideError, apply_overrides

    try:
        data = apply_overrides(data, overrides, PlantParams)
    except OverrideError as err:
        raise PlantConfigError(f"{source}: {err}") from None
    try:
        return PlantParams.model_validate(data)
    except ValidationError as err:
        raise PlantConfigError(format_validation_error(err, source)) from None


def load_plant_params(path: Path | str | None = None, overrides: Sequence[str] = ()) -> PlantParams:
    """Read and validate the plant TOML; ``overrides`` (``"friction.coulomb_N=180"``) apply first."""
    p = Path(path) if path is not None else default_plant_config_path()
    try:
        with p.open("rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        raise PlantConfigError(f"plant config not found: {p}") from None
    except tomllib.TOMLDecodeError as err:
        raise PlantConfigError(f"plant config {p} is not valid TOML: {err}") from None
    return params_from_mapping(data, overrides, source=str(p))


def load_plant_params_or_report(path: Path | str | None, overrides: Sequence[str],
                                prog: str = "hydrotrack-emulator") -> PlantParams | None:
    """For command lines: the params, or None after printing the error (field path, reason) to stderr."""
    import sys

    try:
        return load_plant_params(path, overrides)
    except PlantConfigError as err:
        print(f"{prog}: {err}", file=sys.stderr)
        return None
