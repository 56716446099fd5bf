"""The ``embedded`` HAL backend: the plant runs inside the daemon's process, in lockstep.

Each ``write()`` advances every axis's plant by exactly ``sample_period_s`` with that axis's command
(zero-order hold) and then samples the sensors, so ``read()`` after a ``write()`` returns the
measurement at the new simulated instant. Options:

- ``plant_config``: path of the plant TOML, or None for the repository's ``config/plant.toml``
- ``plant_set``: list of ``"section.key=value"`` overrides
- ``seed``: int, axis i uses ``seed + i`` (default: the params' seed)
- ``initial_position_m``: float for every axis, or a mapping axis name -> float

Ground truth (``truth()``): the plants' own state, filled after every step once asked for (an
experiment asks; the service never does, so its tick pays nothing for it).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError

import hal
from hal.calibration import AxisCalibration
from hal.errors import HalConfigError, HalOptionsError
from hal.options import PREFIX, option_errors
from hal.sample import SensorSample, ValveCommand
from hal.truth import TruthSample
from plant_emulator.model import AxisPlant
from plant_emulator.params import PlantConfigError, PlantParams, load_plant_params


class EmbeddedOptions(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    plant_config: str | None = Field(None, min_length=1)
    plant_set: list[str] | str = Field(default_factory=list)
    seed: int | None = Field(None, ge=0)
    initial_position_m: float | dict[str, float] | None = None


@dataclass(frozen=True, slots=True)
class ResolvedEmbeddedOptions:
    options: EmbeddedOptions
    params: PlantParams
    plant_set: tuple[str, ...]
    seed: int
    initial_positions_m: tuple[float | None, ...]


def parse_embedded_options(axes: Sequence[str], options: Mapping[str, Any]) -> ResolvedEmbeddedOptions:
    """Validate the options and load the plant (a file read, nothing opened): ``HalOptionsError``."""
    def bad(errors: list[tuple[str, str]]) -> HalOptionsError:
        return HalOptionsError(errors, "embedded backend: ")

    def one_line(err: Exception) -> str:  # the plant's errors come one per line
        return "; ".join(line.strip().rstrip(":") for line in str(err).splitlines() if line.strip())

    try:
        o = EmbeddedOptions.model_validate(dict(options))
    except ValidationError as exc:
        raise bad(option_errors(exc, EmbeddedOptions)) from None
    plant_set = (o.plant_set,) if isinstance(o.plant_set, str) else tuple(o.plant_set)
    try:
        params = load_plant_params(o.plant_config, ())
    except PlantConfigError as err:
        raise bad([(f"{PREFIX}.plant_config", one_line(err))]) from None
    if plant_set:
        try:
            params = load_plant_params(o.plant_config, plant_set)
        except PlantConfigError as err:
            raise bad([(f"{PREFIX}.plant_set", one_line(err))]) from None
    ip = o.initial_position_m
    if isinstance(ip, dict):
        unknown = sorted(set(ip) - set(axes))
        if unknown:
            raise bad([(f"{PREFIX}.initial_position_m", f"unknown axis(es) {unknown}; configured: {list(axes)}")])
    positions = tuple(ip.get(ax) if isinstance(ip, dict) else ip for ax in axes)
    stroke = params.cylinder.stroke_m
    errors = [(f"{PREFIX}.initial_position_m" + (f".{ax}" if isinstance(ip, dict) else ""),
               f"initial_position_m {x} outside the stroke [0, {stroke}] of the plant")
              for ax, x in zip(axes, positions, strict=True) if x is not None and not 0.0 <= x <= stroke]
    if errors:
        raise bad(list(dict.fromkeys(errors)))
    seed = params.seed if o.seed is None else o.seed
    return ResolvedEmbeddedOptions(o, params, plant_set, seed, positions)


class EmbeddedBackend(hal.HalBackend):
    name: ClassVar[str] = "embedded"
    lockstep = True
    takes_plant_options: ClassVar[bool] = True

    def __init__(self, axes: Sequence[str], options: Mapping[str, Any], sample_period_s: float) -> None:
        super().__init__(axes, options, sample_period_s)
        self._resolved = self.parse_options(self.axes, self.options, self.sample_period_s)
        self._plant_set = self._resolved.plant_set
        self.plants: tuple[AxisPlant, ...] = ()
        self._samples: tuple[SensorSample, ...] = ()
        self._currents: list[float] = [0.0] * len(self.axes)
        self._safe = False
        self._truth: tuple[TruthSample, ...] = ()

    @classmethod
    def parse_options(cls, axes: Sequence[str], options: Mapping[str, Any],
                      sample_period_s: float) -> ResolvedEmbeddedOptions:
        return parse_embedded_options(axes, options)

    def open(self) -> None:
        if not self._should_open():
            return
        r = self._resolved
        try:
            self.plants = tuple(
                AxisPlant(r.params, seed=r.seed + i, initial_position_m=r.initial_positions_m[i])
                for i in range(len(self.axes))
            )
        except ValueError as err:
            raise HalConfigError(f"embedded backend: {err}") from None
        self._samples = tuple(SensorSample(axis=ax) for ax in self.axes)
        self._currents = [0.0] * len(self.axes)
        self.is_open = True
        self._safe = False
        for plant, sample in zip(self.plants, self._samples, strict=True):
            fill_sample(plant, sample)


    def read(self) -> Sequence[SensorSample]:
        self._require_open()
        return self._samples

    def write(self, commands: Sequence[ValveCommand]) -> None:
        self._require_open()
        if len(commands) != len(self.axes):
            raise HalConfigError(f"embedded backend: {len(commands)} commands for {len(self.axes)} axes")
        currents = self._currents
        for k, cmd in enumerate(commands):
            currents[k] = float(cmd.current_A) if cmd.enable else 0.0  # disabled: safe output
        self._safe = False
        self._advance()

    def advance(self) -> None:
        """Advance one period with the held currents (0 A after ``safe()``): lockstep time passing
        without a new command, e.g. while the daemon holds the valves safe."""
        self._require_open()
        self._advance()

    tick = advance  # the name the plant tests know

    def _advance(self) -> None:
        dt = self.sample_period_s
        currents = self._currents
        for k, plant in enumerate(self.plants):
            plant.step(currents[k], dt)
            fill_sample(plant, self._samples[k])
        if self._truth:
            self._fill_truth()

    def truth(self) -> tuple[TruthSample, ...]:
        self._require_open()
        if not self._truth:
            self._truth = tuple(TruthSample(axis=ax) for ax in self.axes)
            self._fill_truth()
        return self._truth

    def _fill_truth(self) -> None:
        for plant, t, s in zip(self.plants, self._truth, self._samples, strict=True):
            t.seq, t.t_s = s.seq, plant.time_s
            t.position_m, t.velocity_m_per_s = plant.position_m, plant.velocity_m_per_s
            t.acceleration_m_per_s2, t.friction_N, t.spool = plant.acceleration_m_per_s2, plant.friction_N, plant.spool
            t.p_head_Pa, t.p_rod_Pa, t.current_A = plant.p_head_Pa, plant.p_rod_Pa, plant.current_A

    def safe(self) -> None:
        """Hold 0 A from now on (the valve's safe output); the next ``write()`` resumes commands."""
        self._safe = True
        for k in range(len(self._currents)):
            self._currents[k] = 0.0

    def close(self) -> None:
        if self.is_open:
            self.safe()
            self.is_open = False
        self._closed = True
        self._release()

    def calibration(self, axis: str) -> AxisCalibration:
        try:
            k = self.axes.index(axis)
        except ValueError:
            raise HalConfigError(f"embedded backend: unknown axis {axis!r}") from None
        if self.plants:
            return self.plants[k].calibration
        s = self._resolved.params.sensors
        return AxisCalibration(position_resolution_m=s.position_resolution_m,
                               pressure_full_scale_Pa=s.pressure_full_scale_Pa,
                               pressure_span_counts=s.pressure_span_counts)

    @property
    def is_safe(self) -> bool:
        return self._safe


hal.register("embedded", EmbeddedBackend)


def fill_sample(plant: AxisPlant, sample: SensorSample) -> None:
    """The plant's next measurement into ``sample`` (seq + 1, the plant's time), as this backend reads it;
    also for analyses that step an axis on a plant without a backend (bench rest-push, the hold tests)."""
    m = plant.measure()
    cal = plant.calibration
    sample.seq += 1
    sample.t_s = plant.time_s
    sample.position_counts = m.position_counts
    sample.p_head_counts = m.p_head_counts
    sample.p_rod_counts = m.p_rod_counts
    sample.position_m = cal.position_m(m.position_counts)
    sample.p_head_Pa = cal.pressure_Pa(m.p_head_counts)
    sample.p_rod_Pa = cal.pressure_Pa(m.p_rod_counts)
    sample.position_valid = m.position_valid
    sample.p_head_valid = m.p_head_valid
    sample.p_rod_valid = m.p_rod_valid
    sample.valve_failsafe = False
