"""Stability certificate of a gain set: the linear loop model at every operating point and delay, plus
the limit-cycle run with lap and play removed.

Certified means, for the nominal plant of ``config/plant.toml``:

1. every closed-loop pole of the linear model (``loop_model``: no lap, no play, no saturation,
   sliding friction) inside ``radius_limit`` (0.99: a 1 kHz mode that decays at least 1 % per
   sample, i.e. faster than 10 /s) at 0, 1 and 2 samples of loop delay, at every operating point:
   the soft limits and mid-stroke (the oil columns differ), at rest and at the listed speeds in both
   directions. The one mode no loop can move (both pressures together in the area ratio, see
   ``LoopModel.modes``) is reported apart and only needs to be stable;
2. ``limit_cycle``: a step and hold in lockstep with lap = play = 0 whose hold shows no more than
   two sensor counts peak to peak (the run is the daemon's tick, so it and the full ``certify``
   live a floor up, in ``daemon.experiments.limit_cycle``).

Dependency: the daemon reads the plant's parameters (and its linearisation) through
``hal.plant_model()`` (the ``hydrotrack.plant_model`` entry point that ``plant_emulator``
registers), so ``daemon -> hal <- plant_emulator`` holds; only for analysis (``hydrotrack tune``,
the gain search, tests). The service's loop never imports this module. The plant owns its physics,
so the linearisation lives with it; the loop assembly lives with the control code it linearises.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from daemon.config import AxisConfig, DaemonConfig
from daemon.control.controllers import ControlGains
from daemon.control.gains import observer_params
from daemon.control.loop_model import frequency_grid, loop_model, margins

if TYPE_CHECKING:
    from daemon.control.limit_cycle import HoldRipple

RADIUS_LIMIT = 0.99
DELAYS = (0, 1, 2)
SPEEDS_M_PER_S = (0.0, 0.02, 0.1, 0.25)  # each non-zero speed in both directions


@dataclass(frozen=True, slots=True)
class PointResult:
    position_m: float
    velocity_m_per_s: float
    delay_samples: int
    radius: float  # largest |z| of the loop's modes
    pole_Hz: float  # frequency of that pole
    pressure_level_radius: float  # the force-free pressure mode (nan: none found)
    gain_margin_dB: float
    gain_crossing_Hz: float
    phase_margin_deg: float
    phase_crossing_Hz: float


@dataclass(frozen=True, slots=True)
class Certificate:
    gains: ControlGains
    rows: tuple[PointResult, ...]
    radius_limit: float
    ripple: HoldRipple | None = None  # when the run was made
    skipped: tuple[str, ...] = field(default_factory=tuple)

    @property
    def worst(self) -> PointResult:
        return max(self.rows, key=lambda r: r.radius)

    @property
    def linear_ok(self) -> bool:
        return all(r.radius <= self.radius_limit and not r.pressure_level_radius >= 1.0 for r in self.rows)

    @property
    def ok(self) -> bool:
        return self.linear_ok and (self.ripple is None or self.ripple.settled)

    def summary(self, velocity_m_per_s: float, delay_samples: int) -> PointResult:
        """Worst row over positions (and both directions) at one |speed| and delay."""
        sel = [r for r in self.rows if abs(r.velocity_m_per_s) == velocity_m_per_s
               and r.delay_samples == delay_samples]
        worst = max(sel, key=lambda r: r.radius)
        gm = min(sel, key=lambda r: abs(r.gain_margin_dB)).gain_margin_dB
        pm = min(sel, key=lambda r: abs(r.phase_margin_deg)).phase_margin_deg
        return PointResult(worst.position_m, worst.velocity_m_per_s, delay_samples, worst.radius, worst.pole_Hz,
                           max((r.pressure_level_radius for r in sel if not math.isnan(r.pressure_level_radius)),
                               default=math.nan),
                           gm, math.nan, pm, math.nan)


def configured_plant_set(cfg: DaemonConfig) -> list[str]:
    """The ``plant_set`` overrides the config's backend runs its plant with, as a list: the option
    may be one string (``plant_set = "load.moving_mass_kg=40"``), which ``list()`` would split into
    characters."""
    import hal

    extra = hal.plant_options(cfg.hal.backend, cfg.hal.options).get("plant_set") or []
    return [extra] if isinstance(extra, str) else list(extra)


def plant_params_for(cfg: DaemonConfig, plant_set: Sequence[str] = ()):
    """The plant the config's backend runs (its ``plant_config`` and ``plant_set`` options) + overrides."""
    import hal

    opts = hal.plant_options(cfg.hal.backend, cfg.hal.options)
    return hal.plant_model().load_plant_params(opts.get("plant_config"), configured_plant_set(cfg) + list(plant_set))


def positions_m(axis: AxisConfig) -> tuple[float, float, float]:
    lo, hi = axis.limits.soft_min_m, axis.limits.soft_max_m
    return (lo, 0.5 * (lo + hi), hi)


def linear_plants(axis: AxisConfig, plant_params, speeds_m_per_s: Sequence[float] = SPEEDS_M_PER_S
                  ) -> tuple[list, list[str]]:
    """The plant linearised at every operating point (reusable across gain sets), and the points
    skipped because the valve cannot deliver that speed there."""
    import hal

    linearise = hal.plant_model().linearise
    plants, skipped = [], []
    signed = sorted({s * v for v in speeds_m_per_s for s in (1.0, -1.0)}, key=lambda v: (abs(v), v))
    for x in positions_m(axis):
        for v in signed:
            try:
                plants.append(linearise(plant_params, x, v))
            except ValueError as err:  # beyond what the valve can deliver there
                skipped.append(f"x = {x:.3f} m, v = {v:+.2f} m/s: {err}")
    return plants, skipped


def variant_plants(cfg: DaemonConfig, axis_name: str, speeds_m_per_s: Sequence[float] = SPEEDS_M_PER_S
                   ) -> tuple[list, list[str]]:
    """``linear_plants`` of the nominal plant and of every robustness variant the plant model
    declares (``robustness_variants``: payload, seals, supply, oil temperature), pooled: a gain set
    certified on these is certified, gains unchanged, on every one of those machines."""
    import hal

    nominal = plant_params_for(cfg)
    plants: list = []
    skipped: list[str] = []
    for v in hal.plant_model().robustness_variants(nominal):
        p, s = linear_plants(cfg.axes[axis_name], plant_params_for(cfg, v.plant_set), speeds_m_per_s)
        plants += p
        skipped += [f"{v.name}: {x}" for x in s]
    return plants, skipped


def certify_linear(axis: AxisConfig, gains: ControlGains, plant_params, sample_period_s: float,
                   speeds_m_per_s: Sequence[float] = SPEEDS_M_PER_S, delays: Sequence[int] = DELAYS,
                   radius_limit: float = RADIUS_LIMIT, with_margins: bool = True,
                   plants: tuple[list, list[str]] | None = None) -> Certificate:
    obs = observer_params(axis, sample_period_s)
    grid = frequency_grid(sample_period_s) if with_margins else None
    rows: list[PointResult] = []
    plant_list, skipped = plants if plants is not None else linear_plants(axis, plant_params, speeds_m_per_s)
    for plant in plant_list:
        x, v = plant.op.position_m, plant.op.velocity_m_per_s
        for d in delays:
            lm = loop_model(plant, gains, obs, axis.mechanics.head_area_m2, axis.mechanics.rod_area_m2, d)
            modes = lm.modes()  # one eigen-decomposition per loop
            w = max((m for m, level in modes if not level), key=abs)
            level = [abs(m) for m, is_level in modes if is_level]
            if grid is not None:  # with_margins
                mg = margins(grid, lm.return_ratio(grid))
                gm, gmf, pm, pmf = mg.gain_margin_dB, mg.gain_crossing_Hz, mg.phase_margin_deg, mg.phase_crossing_Hz
            else:
                gm = gmf = pm = pmf = math.nan
            rows.append(PointResult(x, v, d, abs(w), abs(np.angle(w)) / (2 * math.pi * sample_period_s),
                                    max(level) if level else math.nan, gm, gmf, pm, pmf))
    return Certificate(gains, tuple(rows), radius_limit, None, tuple(skipped))
