"""The daemon's configuration: TOML validated by pydantic, units in every field name.

Per-axis settings common to all axes go in ``[axis_defaults]``; ``[axes.<name>]`` lists the axes
and overrides what differs (deep-merged over the defaults). Unknown keys are errors, so a typo
never silently falls back to a default. ``load_config`` raises ``ConfigError`` whose ``errors``
are (field path, reason) pairs, which ``hydrotrack check-config`` prints one per line.
"""

from __future__ import annotations

import os
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from daemon.control.controllers import ControllerKind
from daemon.net.config import TargetPolicy, ZenohConfig


def config_dir() -> Path:
    """The repository's ``config/`` (editable install), or ``$HYDROTRACK_CONFIG_DIR``."""
    env = os.environ.get("HYDROTRACK_CONFIG_DIR")
    return Path(env) if env else Path(__file__).resolve().parents[1] / "config"


def default_config_path() -> Path:
    return config_dir() / "hydrotrack.toml"


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Mechanics(_Strict):
    """What the controller knows about the axis: nominal values from the drawings/commissioning."""

    mass_kg: float = Field(25.0, gt=0, description="equivalent moving mass M (eq. 1)")
    head_area_m2: float = Field(1.140e-3, gt=0, description="A_h, 38.1 mm bore")
    rod_area_m2: float = Field(0.942e-3, gt=0, description="A_r, annulus with a 15.9 mm rod")
    stroke_m: float = Field(0.30, gt=0)

    @model_validator(mode="after")
    def _areas(self) -> Mechanics:
        if self.rod_area_m2 >= self.head_area_m2:
            raise ValueError("rod_area_m2 must be smaller than head_area_m2 (single-rod cylinder)")
        return self


class Limits(_Strict):
    soft_min_m: float = 0.010
    soft_max_m: float = 0.290
    velocity_m_per_s: float = Field(0.40, gt=0, description="trajectory planning limit")
    accel_m_per_s2: float = Field(6.0, gt=0, description="trajectory planning limit")

    @model_validator(mode="after")
    def _order(self) -> Limits:
        if not self.soft_min_m < self.soft_max_m:
            raise ValueError("soft_min_m must be below soft_max_m")
        return self


class Valve(_Strict):
    rated_current_mA: float = Field(35.0, gt=0, description="nominal full-flow current (paper: 2.5 mA is 7 %)")


class Design(_Strict):
    """Inputs of the gain design (paper section VI-B, VI-C; ``hydrotrack tune`` prints the result)."""

    natural_frequency_rad_s: float = Field(100.0, gt=0, description="omega_n of eq. 26 (paper: 100)")
    damping_ratio: float = Field(0.7, gt=0, description="zeta of eq. 26 (paper: 0.7)")
    full_current_accel_error_m_per_s2: float = Field(
        35.0, gt=0, description="acceleration error that uses the whole rated current: K3 = i_rated / this (eq. 28)")
    observer_speed_factor: float = Field(4.0, ge=1, description="observers this many times faster than the loop")
    friction_exponent: float = Field(1.5, gt=1, lt=2, description="mu of eq. 8 (paper: 1.5)")
    threshold_velocity_m_per_s: float = Field(0.02, gt=0, description="D_v of eq. 15 (paper: 0.02 m/s)")
    design_move_m: float = Field(0.05, gt=0, description="typical move whose velocity profile sets k via eq. 14")
    design_move_duration_s: float = Field(0.5, gt=0)


class AfcGains(_Strict):
    """Acceleration-feedback gains; a field left out takes the designed value (``hydrotrack tune``)."""

    k1_mA_per_m: float | None = Field(None, gt=0)
    k2_mA_per_m_per_s: float | None = Field(None, ge=0)
    k3_mA_per_m_per_s2: float | None = Field(None, ge=0)
    note: str = ""


class PdGains(_Strict):
    k1_mA_per_m: float = Field(1.0e4, gt=0, description="paper Table II: 1e4 mA/m")
    k2_mA_per_m_per_s: float = Field(110.0, ge=0, description="paper Table II: 110 mA/(m/s)")
    note: str = ""


class ObserverGains(_Strict):
    """Observer gains; left out, they take the designed values."""

    velocity_gain_rad_s: float | None = Field(None, gt=0, description="k_v (paper: 500)")
    friction_gain: float | None = Field(None, gt=0, description="k of eq. 8")
    max_gap_s: float = Field(0.004, gt=0, description="longest sample gap the observer integrates over")


class Controller(_Strict):
    kind: ControllerKind = ControllerKind.AFC
    threshold_current_mA: float = Field(0.0, ge=0, description="i_th of eq. 34 (from the quasi-static test)")
    deadband_error_band_m: float = Field(
        1.0e-4, ge=0, description="i_c ramps over +-this error instead of switching (no chatter at rest)")


class Safety(_Strict):
    """Per-axis supervision (each check latches FAULT with its code; ``daemon/runtime/safety.py``).

    Bounds are in time and physical units so they mean the same at any sample rate. The defaults
    suit the 1 kHz emulated axis; commissioning sets them from the real machine's figures.
    """

    stale_timeout_s: float = Field(0.005, gt=0, description="no new position sample for this long: sensor stale")
    max_speed_m_per_s: float = Field(1.5, gt=0, description="fastest the rod can physically move; a bigger jump between samples is implausible")
    jump_allowance_counts: int = Field(4, ge=0, description="sensor quanta allowed on top of max_speed * dt (noise)")
    soft_limit_margin_m: float = Field(0.002, ge=0, description="measured position beyond a soft limit by more than this: fault")
    following_error_m: float = Field(0.005, gt=0, description="|desired - measured| window while enabled")
    following_error_time_s: float = Field(0.010, ge=0, description="how long the window may be exceeded before the fault")
    pressure_min_Pa: float = Field(-0.5e6, description="a chamber pressure below this (gauge) is a transducer fault")
    pressure_max_Pa: float = Field(12.0e6, description="above this: transducer fault or overload (relief is 9 MPa)")
    pressure_sum_min_Pa: float = Field(
        4.0e6, ge=0, description="p_head + p_rod below this: supply lost (the sum sits near supply, 7 MPa; "
                                 "moves at the planning limits took it no lower than 5.4 MPa)")
    pressure_fault_time_s: float = Field(0.020, ge=0, description="how long a pressure may be out of range before the fault")
    valve_saturation_time_s: float = Field(0.25, gt=0, description="current at its limit for this long while enabled: fault")
    # Motion plausibility (fault position_motion_mismatch; the derivation of every default from the
    # plant's valve and cylinder is in daemon/runtime/safety.py, "Motion plausibility").
    motion_current_mA: float = Field(
        2.5, gt=0, le=100.0, description="valve current beyond which a rod that is not stalled must move: the "
                                         "valve's lap + torque-motor play (2.14 mA here; quasi-static test 2.2 mA) "
                                         "with margin")
    motion_flow_gain_m_per_s_per_A: float = Field(
        6.5, gt=0, le=1000.0, description="least rod speed per ampere beyond motion_current_mA while the draining "
                                          "chamber holds at least stall_drain_pressure_Pa (orifice flow, eqs. 2-3)")
    stall_drain_pressure_Pa: float = Field(
        1.0e6, gt=0, le=50.0e6, description="draining chamber below this: the rod may be stalled (end stop, load); "
                                            "with the other chamber at pressure_sum_min_Pa or more: an end-stop pattern")
    frozen_travel_counts: int = Field(
        8, ge=2, le=1000, description="commanded travel (sensor counts) with not one count of measured motion: fault")
    frozen_time_s: float = Field(
        0.010, gt=0, le=1.0, description="and no count for at least this long (command transport, spool lag, "
                                         "breakaway) before the fault")
    end_stop_pattern_time_s: float = Field(
        0.050, ge=0, le=1.0, description="end-stop pressure pattern this long while the sensor reads mid-stroke: fault "
                                         "(AFC with a 60 kg payload in real time shows it for up to 12 ms)")
    end_stop_zone_m: float = Field(
        0.002, ge=0, le=0.05, description="within this of a stroke end the end-stop pattern is explained by the end stop")


class AxisConfig(_Strict):
    mechanics: Mechanics = Mechanics()
    limits: Limits = Limits()
    valve: Valve = Valve()
    design: Design = Design()
    afc: AfcGains = AfcGains()
    pd: PdGains = PdGains()
    observer: ObserverGains = ObserverGains()
    controller: Controller = Controller()
    safety: Safety = Safety()

    @model_validator(mode="after")
    def _limits_in_stroke(self) -> AxisConfig:
        if self.limits.soft_min_m < 0 or self.limits.soft_max_m > self.mechanics.stroke_m:
            raise ValueError("soft limits must lie inside [0, mechanics.stroke_m]")
        return self

    @model_validator(mode="after")
    def _motion_check_reachable(self) -> AxisConfig:
        # Beyond the rated current the controller never commands: the motion check would be off.
        if self.safety.motion_current_mA >= self.valve.rated_current_mA:
            raise ValueError("safety.motion_current_mA must be below valve.rated_current_mA "
                             "(the motion plausibility check would never run)")
        return self


class LoopConfig(_Strict):
    """The 1 kHz loop thread: real-time set-up, machine-level supervision, start and stop."""

    busy_wait_s: float = Field(0.0, ge=0, description="spin this long before each deadline (costs that share of a core)")
    rt_priority: int = Field(80, ge=0, le=95, description="SCHED_FIFO priority of the loop thread; 0: do not ask")
    helper_priority: int = Field(
        1, ge=0, le=95, description="SCHED_FIFO priority of the daemon's other threads (they share the GIL "
                                    "with the loop: see daemon/loop/rt.py setup_helper_threads); 0: SCHED_OTHER")
    cpus: list[int] | None = Field(None, description="CPU affinity of the loop thread (None: leave as is)")
    lock_memory: bool = True
    gc_freeze: bool = True
    gil_switch_interval_s: float = Field(
        1.0e-4, gt=0, description="sys.setswitchinterval: how long another thread may hold the GIL when the loop wants it")
    overrun_streak_limit: int = Field(5, ge=1, description="this many ticks in a row that overran: fault")
    startup_timeout_s: float = Field(5.0, gt=0, description="good samples from every axis within this, or start-up fails")
    stop_timeout_s: float = Field(5.0, gt=0, description="longest controlled stop on SIGTERM before the valves go safe anyway")
    target_apply_margin_s: float = Field(
        0.001, gt=0, description="a move planned off the tick starts this far ahead (late by up to 10 ms is still taken)")
    auto_enable: bool = Field(False, description="enable every axis as soon as it has good samples (demo, HIL)")
    summary_interval_s: float = Field(5.0, gt=0, description="period of the timing summary in the log")
    telemetry_rows: int = Field(16384, ge=64, description="ring of per-tick rows the publishers read")
    control_socket: str | None = Field(
        None, description="local control socket path (default: $RUNTIME_DIRECTORY/control.sock, else /tmp/hydrotrack-<machine>.sock)")


class LoggingConfig(_Strict):
    level: str = Field("info", pattern="^(debug|info|warning|error|critical)$")
    json_lines: bool | None = Field(None, description="None: JSON lines when stderr is not a terminal")


class Hal(_Strict):
    backend: str = "embedded"
    options: dict[str, Any] = Field(default_factory=dict)


class CompareExperiment(_Strict):
    """The paper's tracking experiment (section VII): one quintic move, both controllers."""

    axis: str = "x"
    start_m: float = 0.125
    distance_m: float = 0.05
    duration_s: float = Field(0.5, gt=0, description="transition time of the quintic")
    hold_before_s: float = Field(0.3, ge=0)
    hold_after_s: float = Field(0.4, ge=0)
    settle_window_s: float = Field(0.1, ge=0, description="metric window past the end of the move")
    max_lag_s: float = Field(0.05, gt=0, description="largest lag searched by eq. 33")
    seed: int = 1


class QuasistaticExperiment(_Strict):
    """Open-loop quasi-static friction test (paper section V-A, Figs. 7-9): i = A sin(2 pi t / T)."""

    axis: str = "x"
    start_m: float = Field(0.15, description="where the test starts (paper: mid-stroke)")
    amplitude_mA: float = Field(2.5, gt=0, description="paper: 2.5 mA, 7 % of the rated current")
    period_s: float = Field(100.0, gt=0, description="paper: 100 s")
    cycles: int = Field(1, ge=1, description="paper: one cycle per friction-velocity curve")
    max_excursion_m: float = Field(0.13, gt=0, description="the guard stops the run beyond start +- this")
    guard_margin_m: float = Field(0.005, ge=0, description="the guard also stops the run this close to a soft limit")
    motion_threshold_m: float = Field(
        0.5e-3, gt=0, description="travel that counts as gross motion (the seals' pre-sliding alone reaches ~0.2 mm)")
    onset_velocity_m_per_s: float = Field(
        2e-4, gt=0, description="motion starts where the off-line velocity last rose through this before it")
    velocity_cutoff_Hz: float = Field(2.0, gt=0, description="off-line delay-free differentiator's cutoff")
    force_cutoff_Hz: float = Field(5.0, gt=0, description="zero-phase smoothing of the force before peaks are taken")
    settle_s: float = Field(1.0, ge=0, description="at rest on the start, closed loop, before the valve goes open loop")
    seed: int = 1


class SinusoidExperiment(_Strict):
    """Proportional control on x_d = c - A cos(2 pi t / T) (the paper's eqs. 19-20; their values were
    lost in extraction), with the friction observer off-line (Figs. 10-11) or live (Fig. 13)."""

    axis: str = "x"
    center_m: float = 0.15
    amplitude_m: float = Field(0.05, gt=0)
    period_s: float = Field(2.0, gt=0)
    cycles: int = Field(4, ge=1)
    p_gain_mA_per_m: float = Field(1.0e4, gt=0, description="the paper's P controller: deliberately low gain")
    settle_s: float = Field(0.5, ge=0)
    velocity_cutoff_Hz: float = Field(25.0, gt=0, description="off-line differentiator for the off-line observer")
    friction_gain: float | None = Field(None, gt=0, description="k of eq. 8; None: the axis's observer gain")
    friction_exponent: float | None = Field(None, gt=1, lt=2, description="mu of eq. 8; None: the axis's")
    velocity_gain_rad_s: float | None = Field(None, gt=0, description="k_v of the live filter; None: the axis's")
    coulomb_min_speed_m_per_s: float = Field(
        0.05, gt=0, description="the Coulomb/viscous fit uses friction at this speed or more (Stribeck term gone)")
    seed: int = 1


class ConvergenceExperiment(SinusoidExperiment):
    """The sinusoid run with the live friction estimate reset mid-run (paper Fig. 12, eqs. 12-14)."""

    reset_at_s: float = Field(4.0, gt=0, description="time into the sinusoid when a_hat is reset")
    reset_value_N: float = Field(0.0, description="the paper resets the estimate to zero")
    fraction: float = Field(0.0067, gt=0, lt=1, description="convergence criterion: 0.67 % = e^-5")


class NearLimitExperiment(_Strict):
    """The tracking comparison on a move that comes within ``approach_m`` of both soft limits (Fig. 20)."""

    axis: str = "x"
    approach_m: float = Field(0.00127, ge=0, description="paper: within 1.27 mm of the limits of motion")
    duration_s: float | None = Field(None, gt=0, description="None: the shortest the velocity/accel limits allow")
    hold_before_s: float = Field(0.3, ge=0)
    hold_after_s: float = Field(0.5, ge=0)
    settle_window_s: float = Field(0.1, ge=0)
    max_lag_s: float = Field(0.05, gt=0)
    seed: int = 1


class Experiments(_Strict):
    compare: CompareExperiment = CompareExperiment()
    quasistatic: QuasistaticExperiment = QuasistaticExperiment()
    observer: SinusoidExperiment = SinusoidExperiment()
    convergence: ConvergenceExperiment = ConvergenceExperiment()
    near_limit: NearLimitExperiment = NearLimitExperiment()


class DaemonConfig(_Strict):
    machine: str = "line1"
    sample_period_s: float = Field(0.001, gt=0, le=0.01)
    hal: Hal = Hal()
    loop: LoopConfig = LoopConfig()
    logging: LoggingConfig = LoggingConfig()
    axes: dict[str, AxisConfig] = Field(default_factory=lambda: {"x": AxisConfig(), "y": AxisConfig()})
    experiments: Experiments = Experiments()
    zenoh: ZenohConfig = ZenohConfig()
    targets: TargetPolicy = TargetPolicy()

    @model_validator(mode="before")
    @classmethod
    def _apply_axis_defaults(cls, data: Any) -> Any:
        if not isinstance(data, Mapping):
            return data
        data = dict(data)
        defaults = data.pop("axis_defaults", None)
        if defaults is not None:
            axes = data.get("axes", {"x": {}, "y": {}})
            if not isinstance(axes, Mapping):
                return data  # let field validation report the type error
            data["axes"] = {name: _deep_merge(defaults, own if isinstance(own, Mapping) else {})
                            for name, own in axes.items()}
        return data

    @model_validator(mode="after")
    def _axes(self) -> DaemonConfig:
        if not self.axes:
            raise ValueError("at least one axis must be configured")
        for name in self.axes:
            if not name.isidentifier():
                raise ValueError(f"axis name {name!r} must be a plain identifier")
        if self.experiments.compare.axis not in self.axes:
            raise ValueError(f"experiments.compare.axis {self.experiments.compare.axis!r} is not a configured axis")
        return self


def _deep_merge(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        out[k] = _deep_merge(out[k], v) if isinstance(v, Mapping) and isinstance(out.get(k), Mapping) else v
    return out


class ConfigError(Exception):
    """Invalid configuration; ``errors`` lists (field path, reason)."""

    def __init__(self, source: str, errors: list[tuple[str, str]]) -> None:
        self.source = source
        self.errors = errors
        lines = "\n".join(f"  {path}: {reason}" for path, reason in errors)
        super().__init__(f"invalid configuration {source}:\n{lines}")


def _format_loc(loc: tuple[Any, ...]) -> str:
    return ".".join(str(p) for p in loc) or "(top level)"


def parse_config(data: Mapping[str, Any], source: str = "<dict>") -> DaemonConfig:
    try:
        return DaemonConfig.model_validate(data)
    except ValidationError as exc:
        errors = [(_format_loc(e["loc"]), e["msg"]) for e in exc.errors()]
        raise ConfigError(source, errors) from None


def apply_overrides(data: dict[str, Any], overrides: list[str] | tuple[str, ...], source: str) -> dict[str, Any]:
    """``["hal.options.port=47111", 'hal.backend="emulator"']`` into the raw TOML data.

    The value is read as a TOML value (numbers, booleans, strings in quotes, arrays); a bare word
    that is not valid TOML is taken as a string, so ``hal.backend=emulator`` works too.
    """
    errors = []
    for item in overrides:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key:
            errors.append((item, "an override is KEY=VALUE with a dotted key"))
            continue
        try:
            value = tomllib.loads(f"v = {text}")["v"]
        except tomllib.TOMLDecodeError:
            value = text.strip()
        node = data
        parts = key.split(".")
        for part in parts[:-1]:
            nxt = node.setdefault(part, {})
            if not isinstance(nxt, dict):
                errors.append((key, f"{part} is not a table"))
                break
            node = nxt
        else:
            node[parts[-1]] = value
    if errors:
        raise ConfigError(source, errors)
    return data


def load_config(path: Path | str | None = None, overrides: list[str] | tuple[str, ...] = ()) -> DaemonConfig:
    """Load and validate ``path`` (default: ``config/hydrotrack.toml``), then ``overrides``."""
    p = Path(path) if path is not None else default_config_path()
    try:
        with p.open("rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(str(p), [("(file)", "no such file")]) from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(str(p), [("(syntax)", str(exc))]) from None
    if overrides:
        data = apply_overrides(data, overrides, str(p))
    return parse_config(data, str(p))
