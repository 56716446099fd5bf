"""The daemon's configuration: TOML validated by pydantic, units in every field name.

Per-axis settings common to all axes go in ``[axis_defaults]``; ``[axes.<name>]`` lists the axes
and overrides what differs (deep-merged over the defaults). Unknown keys are errors, so a typo
never silently falls back to a default. ``load_config`` raises ``ConfigError`` whose ``errors``
are (field path, reason) pairs, which ``hydrotrack check-config`` prints one per line.

Every number must be finite (``allow_inf_nan=False`` on every model: no setting here means
anything at infinity, and an infinite time-out or window silently turns its check off). Every
bound has a range with its physical reason next to it; checks between fields (ordering, margins
inside the stroke, memory of the telemetry ring) run in the models' ``after`` validators and name
the field they blame (``_cross``).
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Mapping
from enum import Enum
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from daemon import config_locate
from daemon.net.config import TargetPolicy, ZenohConfig
from daemon.telemetry_pins import row_width


def config_dir() -> Path:
    """The packaged config directory (``config/``), or ``$HYDROTRACK_CONFIG_DIR``."""
    return config_locate.data_dir()


def default_config_path() -> Path:
    """The packaged default config (not the lookup order: that is ``config_locate.locate_config``)."""
    return config_locate.packaged_config_path()


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


_CROSS_TAG = "@"  # a cross-field message: "@rel.path: reason", one per line (see parse_config)


def _cross(errors: list[tuple[str, str]]) -> None:
    """Raise the cross-field errors of one model, each with the path (relative to the model) of
    the field it blames, so ``parse_config`` reports ``axes.x.safety.following_error_m: ...``
    rather than the model as a whole."""
    if errors:
        raise ValueError("\n".join(f"{_CROSS_TAG}{path}: {reason}" for path, reason in errors))


class Mechanics(_Strict):
    """What the controller knows about the axis: nominal values from the drawings/commissioning."""

    # Upper bounds: a cutter carriage on a 2-axis manipulator, generously; a value beyond them is a
    # unit slip (g for kg, mm^2 for m^2), not a bigger machine.
    mass_kg: float = Field(25.0, gt=0, le=1000.0, description="equivalent moving mass M (eq. 1)")
    head_area_m2: float = Field(1.140e-3, gt=0, le=0.1, description="A_h, 38.1 mm bore (0.1 m^2: a 357 mm bore)")
    rod_area_m2: float = Field(0.942e-3, gt=0, le=0.1, description="A_r, annulus with a 15.9 mm rod")
    stroke_m: float = Field(0.30, gt=0, le=5.0, description="usable travel between the end stops")

    @model_validator(mode="after")
    def _areas(self) -> Mechanics:
        if self.rod_area_m2 >= self.head_area_m2:
            _cross([("rod_area_m2", "must be smaller than head_area_m2 (single-rod cylinder)")])
        return self


class Limits(_Strict):
    soft_min_m: float = Field(0.010, ge=0, description="inside [0, mechanics.stroke_m] (checked by the axis)")
    soft_max_m: float = Field(0.290, gt=0)
    # A valve-driven cylinder moves at tenths of a metre per second; 5 m/s and 200 m/s^2 (20 g)
    # are beyond any electrohydraulic axis, so a larger value is a typo that would plan moves
    # the valve cannot follow (and the following-error check would then fault every move).
    # Below 1 mm/s (a target's own lower bound too) or 0.01 m/s^2 a move over the stroke outlasts any
    # targets.max_move_time_s; at 1e-300 the quintic's T^5 overflowed inside the planner.
    velocity_m_per_s: float = Field(0.40, ge=1.0e-3, le=5.0, description="trajectory planning limit")
    accel_m_per_s2: float = Field(6.0, ge=1.0e-2, le=200.0, description="trajectory planning limit")

    @model_validator(mode="after")
    def _order(self) -> Limits:
        if not self.soft_min_m < self.soft_max_m:
            _cross([("soft_min_m", "soft_min_m must be below soft_max_m")])
        return self


class Valve(_Strict):
    # Servo valves are rated in tens of mA, proportional valves up to a few A; 1 A is the
    # CiA 408 backend's own bound (hal/canopen/options.py).
    rated_current_mA: float = Field(35.0, gt=0, le=1000.0,
                                    description="nominal full-flow current (paper: 2.5 mA is 7 %)")


class Design(_Strict):
    """Inputs of the gain design (paper section VI-B, VI-C; ``hydrotrack tune`` prints the result)."""

    # omega_n: 2000 rad/s (318 Hz) is already past half the 500 Hz Nyquist frequency of the 1 kHz
    # loop, 20x the paper's design; zeta past 10 is no longer a design.
    natural_frequency_rad_s: float = Field(100.0, gt=0, le=2000.0, description="omega_n of eq. 26 (paper: 100)")
    damping_ratio: float = Field(0.7, gt=0, le=10.0, description="zeta of eq. 26 (paper: 0.7)")
    full_current_accel_error_m_per_s2: float = Field(
        35.0, gt=0, le=1000.0,
        description="acceleration error that uses the whole rated current: K3 = i_rated / this (eq. 28)")
    observer_speed_factor: float = Field(4.0, ge=1, le=100.0,
                                         description="observers this many times faster than the loop")
    friction_exponent: float = Field(1.5, gt=1, lt=2, description="mu of eq. 8 (paper: 1.5)")
    threshold_velocity_m_per_s: float = Field(0.02, gt=0, le=5.0, description="D_v of eq. 15 (paper: 0.02 m/s)")
    # Floors: a design move shorter than 1 mm (40 sensor counts) or 10 ms (10 samples) is no
    # velocity profile at all; 1e-300 s validated once and divided by zero in the quintic.
    design_move_m: float = Field(0.05, ge=1e-3, le=5.0,
                                 description="typical move whose velocity profile sets k via eq. 14")
    design_move_duration_s: float = Field(0.5, ge=0.01, le=60.0,
                                          description="its duration (at least ten 1 ms samples)")


# Gain ceilings, 100x the paper's Table II values (1e4 mA/m, 110 mA/(m/s), 1 mA/(m/s^2)): at 1e6
# mA/m one 25 um sensor count alone commands 25 mA, about the rated current, so the loop is a
# relay; past these a gain is a unit slip, never a tuning (the searches stay far inside them).
_K1_MAX = 1.0e6
_K2_MAX = 1.0e4
_K3_MAX = 100.0


class AfcGains(_Strict):
    """Acceleration-feedback gains; a field left out takes the designed value (``hydrotrack tune``)."""

    k1_mA_per_m: float | None = Field(None, gt=0, le=_K1_MAX)
    k2_mA_per_m_per_s: float | None = Field(None, ge=0, le=_K2_MAX)
    k3_mA_per_m_per_s2: float | None = Field(None, ge=0, le=_K3_MAX)
    note: str = ""


class PdGains(_Strict):
    k1_mA_per_m: float = Field(1.0e4, gt=0, le=_K1_MAX, description="paper Table II: 1e4 mA/m")
    k2_mA_per_m_per_s: float = Field(110.0, ge=0, le=_K2_MAX, description="paper Table II: 110 mA/(m/s)")
    note: str = ""


class ObserverGains(_Strict):
    """Observer gains; left out, they take the designed values."""

    # The observer caps its per-step gain at 1 (daemon/control/observer.py), so a big k_v is safe
    # numerically; 1e5 rad/s is 200x the paper's 500 and 16x the 1 kHz sampling rate (6283 rad/s),
    # where the filter is no filter at all.
    velocity_gain_rad_s: float | None = Field(None, gt=0, le=1.0e5, description="k_v (paper: 500)")
    friction_gain: float | None = Field(None, gt=0, le=1.0e7, description="k of eq. 8 (3300 N*(s/m)^mu here)")
    max_gap_s: float = Field(0.004, gt=0, le=0.1, description="longest sample gap the observer integrates over")


# (str, Enum), not StrEnum: StrEnum would change str(kind) from 'ControllerKind.PD' to 'pd' in
# every message and file that prints one. Defined here, the value type of ``controller.kind``;
# ``daemon.control.controllers`` (which implements the two laws) re-exports it.
class ControllerKind(str, Enum):  # noqa: UP042 - see above
    PD = "pd"
    AFC = "afc"


class Controller(_Strict):
    kind: ControllerKind = ControllerKind.AFC
    # i_th is a fraction of the rated current (paper: ~2.2 of 35 mA); the axis checks it against
    # valve.rated_current_mA.
    threshold_current_mA: float = Field(0.0, ge=0, le=1000.0, description="i_th of eq. 34 (from the quasi-static test)")
    deadband_error_band_m: float = Field(
        1.0e-4, ge=0, le=0.01, description="i_c ramps over +-this error instead of switching (no chatter at rest)")
    # Feed-forward, the same for both laws (daemon/control/controllers.py; designed from the plant by
    # `hydrotrack tune`, daemon/control/feedforward.py). 0 reproduces eqs. 35-36. Ceilings: 1e4 mA per
    # m/s is 100x a 0.5 m/s valve's 70 mA/(m/s); 10 mA/N would put the rated current on 3.6 N.
    velocity_ff_mA_per_m_per_s: float = Field(0.0, ge=0, le=1.0e4, description="1/K_v: current per desired velocity")
    accel_ff_mA_per_m_per_s2: float = Field(
        0.0, ge=0, le=_K3_MAX, description="tau_v/K_v + M/(A K_p): current per desired acceleration")
    friction_ff_mA_per_N: float = Field(
        0.0, ge=0, le=10.0, description="1/(A K_p): current per newton of the observer's friction estimate")
    friction_ff_velocity_m_per_s: float = Field(
        1.0e-3, gt=0, le=1.0, description="sgn(v_d) of the friction feed-forward ramps over +-this")
    rest_deadzone_m: float = Field(
        0.0, ge=0, le=0.01, description="desired_velocity mode: at rest, i_th on sgn(x_d - x) beyond this error "
                                        "(ramped in over as much again); 0: off")
    # The breakaway ramp (daemon/control/stick_recovery.py): at rest, stuck beyond breakaway_engage_m, an
    # extra current on the error's sign grows at this rate until the rod moves; bled off once it moves or
    # is inside breakaway_engage_m. The total never passes 0.9 of safety.motion_current_mA.
    breakaway_ramp_mA_per_s: float = Field(
        0.0, ge=0, le=1000.0, description="growth of the breakaway ramp while stuck short at rest; 0: off")
    breakaway_max_mA: float = Field(2.5, ge=0, le=1000.0, description="largest extra current of the breakaway ramp")
    breakaway_engage_m: float = Field(
        7.5e-5, gt=0, le=0.01, description="the breakaway ramp acts only beyond this error (inside the "
                                           "in-position tolerance)")
    breakaway_still_m_per_s: float = Field(
        2.0e-3, gt=0, le=1.0, description="the rod counts as stuck below this observed speed")
    breakaway_bleed_s: float = Field(
        0.01, gt=0, le=1.0, description="time constant of the breakaway ramp's bleed-off once the rod moves")
    breakaway_give_up_s: float = Field(
        0.2, gt=0, le=5.0, description="the breakaway ramp at its limit this long with the rod still: the fault "
                                       "position_motion_mismatch (a frozen position sensor, or stuck beyond reach)")
    # The rest guard (daemon/control/rest_guard.py): at rest within breakaway_engage_m (every error with
    # the ramp off), a current above rest_probe_current_mA held rest_verify_s with the reading unchanged
    # is held at rest_probe_current_mA until the reading changes (a stuck rod springs back a count); a
    # current at or below the one the rod was seen to stick at is probed again after rest_reverify_s.
    rest_verify_s: float = Field(
        0.03, ge=0, le=1.0, description="at rest, a current above rest_probe_current_mA held this long with the "
                                        "position reading unchanged is probed; 0: off (a frozen sensor then "
                                        "lets the rest push move the rod unseen)")
    rest_reverify_s: float = Field(
        1.0, gt=0, le=60.0, description="at rest, a current the rod has been seen to stick at is probed again "
                                         "after this long with the reading unchanged (a sensor that froze later)")
    rest_probe_current_mA: float = Field(
        0.0, ge=0, le=1000.0, description="the current a probe holds: 0, the valve's null, where the commissioned "
                                          "axis holds; any more creeps the cold oil's rod (0.25 mA: 0.03 mm/s)")
    deadband_correction: Literal["error", "desired_velocity"] = Field(
        "error", description="i_c of eq. 34 on sgn(x_d - x) (the paper's), or i_th on sgn(v_d) while "
                             "|v_d| < design.threshold_velocity_m_per_s (daemon/control/controllers.py)")


class Safety(_Strict):
    """Per-axis supervision (each check latches FAULT with its code; ``daemon/runtime/safety.py``).

    Bounds are in time and physical units so they mean the same at any sample rate. The defaults
    suit the 1 kHz emulated axis; commissioning sets them from the real machine's figures.
    """

    # Ranges: every bound here guards the machine, so none may be so loose that its check can
    # never fire. Times: a rod at the planning speed covers 0.4 m in a second, more than the whole
    # stroke, so a time-out or filter time over 1 s guards nothing (saturation: 10 s, a long
    # move against a load). Checks against the axis's own stroke, limits and the sample period are
    # in AxisConfig and DaemonConfig below.
    stale_timeout_s: float = Field(0.005, gt=0, le=1.0,
                                   description="no new position sample for this long: sensor stale")
    max_speed_m_per_s: float = Field(
        1.5, gt=0, le=10.0,
        description="fastest the rod can physically move; a bigger jump between samples is implausible "
                    "(10 m/s: no valve-driven cylinder moves that fast)")
    jump_allowance_counts: int = Field(4, ge=0, le=1000,
                                       description="sensor quanta allowed on top of max_speed * dt (noise)")
    soft_limit_margin_m: float = Field(
        0.002, ge=0, le=0.1, description="measured position beyond a soft limit by more than this: fault "
                                         "(the fault threshold must stay inside the stroke)")
    following_error_m: float = Field(
        0.005, gt=0, le=0.05, description="|desired - measured| window while enabled (5 cm off its path the "
                                          "blade has already cut wrong)")
    following_error_time_s: float = Field(0.010, ge=0, le=1.0,
                                          description="how long the window may be exceeded before the fault")
    # Gauge pressures: physically never below -0.1 MPa (vacuum); the floor sits below it so that
    # a reading there is a transducer fault, and -1 MPa is as low as that floor can mean
    # anything. 70 MPa (700 bar) is the top of industrial hydraulics.
    pressure_min_Pa: float = Field(-0.5e6, ge=-1.0e6, lt=70.0e6,
                                   description="a chamber pressure below this (gauge) is a transducer fault")
    pressure_max_Pa: float = Field(12.0e6, gt=0, le=70.0e6,
                                   description="above this: transducer fault or overload (relief is 9 MPa)")
    pressure_sum_min_Pa: float = Field(
        4.0e6, ge=0, le=140.0e6,
        description="p_head + p_rod below this: supply lost (the sum sits near supply, 7 MPa; "
                    "moves at the planning limits took it no lower than 5.4 MPa)")
    pressure_fault_time_s: float = Field(0.020, ge=0, le=1.0,
                                         description="how long a pressure may be out of range before the fault")
    valve_saturation_time_s: float = Field(0.25, gt=0, le=10.0,
                                           description="current at its limit for this long while enabled: fault")

    # Motion plausibility (fault position_motion_mismatch; the derivation of every default from the
    # plant's valve and cylinder is in daemon/runtime/safety.py, "Motion plausibility").
    motion_current_mA: float = Field(
        5.5, gt=0, le=100.0,
        description="valve current beyond which a rod that is not stalled must move: the quasi-static "
                    "threshold of the worst machine the gains are certified for (4.5 mA: hot oil) with margin")
    motion_flow_gain_m_per_s_per_A: float = Field(
        4.0, ge=0.1, le=1000.0, description="least rod speed per ampere beyond motion_current_mA while the draining "
                                          "chamber holds at least stall_drain_pressure_Pa (orifice flow, eqs. 2-3)")
    stall_drain_pressure_Pa: float = Field(
        1.0e6, gt=0, le=50.0e6,
        description="draining chamber below this: the rod may be stalled (end stop, load); with the other "
                    "chamber at pressure_sum_min_Pa or more: an end-stop pattern")
    frozen_travel_counts: int = Field(
        8, ge=2, le=200, description="commanded travel (sensor counts) with not one count of measured motion: fault "
                                     "(200 counts, 5 mm at 25 um: past the following-error window it guards nothing)")
    frozen_time_s: float = Field(
        0.010, gt=0, le=1.0, description="and no count for at least this long (command transport, spool lag, "
                                         "breakaway) before the fault")
    end_stop_pattern_time_s: float = Field(
        0.050, ge=0, le=1.0, description="end-stop pressure pattern this long while the sensor reads mid-stroke: fault "
                                         "(AFC with a 60 kg payload in real time shows it for up to 12 ms)")
    end_stop_zone_m: float = Field(
        0.002, ge=0, le=0.05,
        description="within this of a stroke end the end-stop pattern is explained by the end stop")

    @model_validator(mode="after")
    def _pressure_order(self) -> Safety:
        errors = []
        if not self.pressure_min_Pa < self.pressure_max_Pa:
            errors.append(("pressure_min_Pa", f"must be below pressure_max_Pa ({self.pressure_max_Pa:g} Pa)"))
        if not self.pressure_sum_min_Pa < 2 * self.pressure_max_Pa:
            errors.append(("pressure_sum_min_Pa", "must be below twice pressure_max_Pa (both chambers at their "
                                                  "maximum), or supply-lost fires on every sample"))
        _cross(errors)
        return self

    @model_validator(mode="after")
    def _motion_order(self) -> Safety:
        # A free rod's draining chamber sits near half the supply (3.1-3.7 MPa of 7): a stall
        # threshold at half the supply-lost threshold or above would call every free rod stalled
        # and gate the frozen check off.
        if not self.stall_drain_pressure_Pa < 0.5 * self.pressure_sum_min_Pa:
            _cross([("stall_drain_pressure_Pa", f"must be below half of pressure_sum_min_Pa "
                                                f"({0.5 * self.pressure_sum_min_Pa:g} Pa): a free rod's draining "
                                                "chamber would read as stalled and the frozen check could never fire")])
        return self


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
    def _consistent(self) -> AxisConfig:
        lim, s, stroke = self.limits, self.safety, self.mechanics.stroke_m
        errors = []
        if lim.soft_max_m > stroke:
            errors.append(("limits.soft_max_m", f"{lim.soft_max_m:g} m is outside the stroke "
                                                f"[0, mechanics.stroke_m = {stroke:g} m]"))
        # The soft-limit fault fires at soft limit +- margin; past an end stop the rod never gets there.
        if lim.soft_min_m - s.soft_limit_margin_m < 0 or lim.soft_max_m + s.soft_limit_margin_m > stroke:
            errors.append(("safety.soft_limit_margin_m",
                           f"{s.soft_limit_margin_m:g} m puts the soft-limit fault outside the stroke (soft limits "
                           f"{lim.soft_min_m:g}..{lim.soft_max_m:g} m, stroke {stroke:g} m): the rod would reach "
                           "its end stop first and the check could never fire"))
        travel = lim.soft_max_m - lim.soft_min_m
        if s.following_error_m >= travel:
            errors.append(("safety.following_error_m", f"{s.following_error_m:g} m is not smaller than the travel "
                                                       f"between the soft limits ({travel:g} m): it can never fire"))
        if s.max_speed_m_per_s <= lim.velocity_m_per_s:
            errors.append(("safety.max_speed_m_per_s",
                           f"must exceed the planning limit limits.velocity_m_per_s ({lim.velocity_m_per_s:g} m/s), "
                           "or a planned move reads as an implausible jump"))
        if self.controller.threshold_current_mA >= 0.5 * self.valve.rated_current_mA:
            errors.append(("controller.threshold_current_mA",
                           f"must be below half of valve.rated_current_mA ({self.valve.rated_current_mA:g} mA): "
                           "i_th is the valve's quasi-static threshold (paper: ~7 % of rated), more is a relay, "
                           "not a correction"))
        c = self.controller
        if c.breakaway_ramp_mA_per_s > 0.0 and c.breakaway_max_mA >= 0.5 * self.valve.rated_current_mA:
            errors.append(("controller.breakaway_max_mA",
                           f"must be below half of valve.rated_current_mA ({self.valve.rated_current_mA:g} mA): "
                           "the ramp overcomes static friction, more is no correction"))
        if c.rest_verify_s > 0.0 and self.controller.threshold_current_mA > 0.0 \
                and c.rest_probe_current_mA >= 0.5 * self.controller.threshold_current_mA:
            errors.append(("controller.rest_probe_current_mA",
                           f"must be below half of controller.threshold_current_mA "
                           f"({self.controller.threshold_current_mA:g} mA): the probe holds a rod whose sensor may be "
                           "frozen, so it must move no rod (cold oil breaks away at 0.4 x i_th)"))
        if self.design.design_move_m >= stroke:
            errors.append(("design.design_move_m", f"must be shorter than the stroke ({stroke:g} m)"))
        # Beyond the rated current the controller never commands: the motion check would be off.
        if s.motion_current_mA >= self.valve.rated_current_mA:
            errors.append(("safety.motion_current_mA", f"must be below valve.rated_current_mA "
                                                       f"({self.valve.rated_current_mA:g} mA): the motion "
                                                       "plausibility check could never fire"))
        if 2 * s.end_stop_zone_m >= stroke:
            errors.append(("safety.end_stop_zone_m", f"the two end zones cover the whole stroke ({stroke:g} m): "
                                                     "the end-stop pattern check could never fire"))
        _cross(errors)
        return self


class LoopConfig(_Strict):
    """The 1 kHz loop thread: real-time set-up, machine-level supervision, start and stop."""

    busy_wait_s: float = Field(0.0, ge=0, le=0.01,
                               description="spin this long before each deadline (costs that share of a core; "
                                           "below sample_period_s)")
    rt_priority: int = Field(80, ge=0, le=95, description="SCHED_FIFO priority of the loop thread; 0: do not ask")
    helper_priority: int = Field(
        1, ge=0, le=95, description="SCHED_FIFO priority of the daemon's other threads (they share the GIL "
                                    "with the loop: see daemon/timing/rt.py setup_helper_threads); 0: SCHED_OTHER")
    cpus: list[Annotated[int, Field(ge=0, le=4095)]] | None = Field(
        None, min_length=1, description="CPU affinity of the loop thread; every other thread of the daemon is "
                                        "moved off these CPUs (None: leave as is; docs/realtime.md)")
    helper_cpus: list[Annotated[int, Field(ge=0, le=4095)]] | None = Field(
        None, min_length=1, description="CPUs of every other thread when loop.cpus is set (None: every CPU the "
                                        "process may use but the loop's)")
    lock_memory: bool = True
    gc_freeze: bool = True
    # More than one sample period is no interval for the loop's deadline (the loop would miss it).
    gil_switch_interval_s: float = Field(
        1.0e-4, ge=1e-6, le=0.01,
        description="sys.setswitchinterval: how long another thread may hold the GIL when the loop wants it")
    # 1000 ticks (1 s at 1 kHz) of overruns in a row is a loop that does not run: beyond it the
    # streak check is off in all but name.
    overrun_streak_limit: int = Field(5, ge=1, le=1000, description="this many ticks in a row that overran: fault")
    # Start-up waits for a bus to come up (CAN devices boot in seconds); a stop is bounded by
    # systemd's TimeoutStopSec. Ten minutes is past any of them.
    startup_timeout_s: float = Field(5.0, gt=0, le=600.0,
                                     description="good samples from every axis within this, or start-up fails")
    stop_timeout_s: float = Field(5.0, gt=0, le=600.0,
                                  description="longest controlled stop on SIGTERM before the valves go safe anyway")
    target_apply_margin_s: float = Field(
        0.001, gt=0, le=0.1,
        description="a move planned off the tick starts this far ahead (late by up to 10 ms is still taken)")
    auto_enable: bool = Field(False, description="enable every axis as soon as it has good samples (demo, HIL)")
    summary_interval_s: float = Field(5.0, gt=0, le=3600.0, description="period of the timing summary in the log")
    # The ring is allocated at start-up and locked in RAM (mlockall): its size is also checked
    # against _TELEMETRY_RING_MAX_BYTES for the configured axes (DaemonConfig).
    telemetry_rows: int = Field(16384, ge=64, le=1 << 20, description="ring of per-tick rows the publishers read")
    control_socket: str | None = Field(
        None, description="local control socket path (default: $RUNTIME_DIRECTORY/control.sock, "
                          "else /tmp/hydrotrack-<machine>.sock)")
    control_max_connections: int = Field(
        16, ge=1, le=1024,
        description="control socket clients served at once; the next one is refused with an error line")
    control_idle_timeout_s: float = Field(
        10.0, gt=0, le=3600,
        description="a control client that completes no request (or takes no reply) for this long is closed")
    lock_dir: str | None = Field(
        None, description="directory of the single-instance lock files (default: $RUNTIME_DIRECTORY, else "
                          "/run/hydrotrack if writable, else <tmp>/hydrotrack-locks-<uid>)")


class LoggingConfig(_Strict):
    level: str = Field("info", pattern="^(debug|info|warning|error|critical)$")
    json_lines: bool | None = Field(None, description="None: JSON lines when stderr is not a terminal")


class Hal(_Strict):
    """The backend's own options are checked by the backend (``HalBackend.validate_options``):
    ``validate_hal`` below, run by ``check-config`` and ``run`` before anything opens."""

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


#: Largest telemetry ring: it is allocated at start-up and locked in RAM with the rest of the
#: process (mlockall), so it counts against the unit's LimitMEMLOCK; 64 MiB is 4 minutes of two
#: axes at 1 kHz, far more than any reader lags.
_TELEMETRY_RING_MAX_BYTES = 64 << 20

#: A machine name is one Zenoh key chunk, a file-name part (control socket, lock) and a log field:
#: letters, digits, '_', '-', '.', starting with a letter or digit; no wildcard ('*', '$'),
#: selector ('?', '#') or separator ('/') character can pass.
_MACHINE_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$"


class DaemonConfig(_Strict):
    machine: str = Field("line1", description="one Zenoh key chunk: hydrotrack/<machine>/...; no wildcards or '/'")
    # 0.1 ms: the Python tick takes a few hundred microseconds; 10 ms: the paper's axis needs 1 kHz
    # (section II) and the hydraulic resonance (~100 Hz) is not controllable sampled slower.
    sample_period_s: float = Field(0.001, ge=1.0e-4, le=0.01)
    hal: Hal = Hal()
    loop: LoopConfig = LoopConfig()
    logging: LoggingConfig = LoggingConfig()
    axes: dict[str, AxisConfig] = Field(default_factory=lambda: {"x": AxisConfig(), "y": AxisConfig()})
    experiments: Experiments = Experiments()
    zenoh: ZenohConfig = ZenohConfig()
    targets: TargetPolicy = TargetPolicy()

    @field_validator("machine")
    @classmethod
    def _machine_name(cls, v: str) -> str:
        if not re.fullmatch(_MACHINE_PATTERN, v):
            raise ValueError(f"{v!r} is not a machine name: 1 to 64 letters, digits, '_', '-' or '.', starting with "
                             "a letter or digit (it is one Zenoh key chunk, so no '*', '$', '?', '#', '/' or spaces)")
        return v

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
            _cross([("axes", "at least one axis must be configured")])
        errors = []
        for name in self.axes:
            if not name.isidentifier():
                errors.append((f"axes.{name}", f"axis name {name!r} must be a plain identifier"))
        for exp_name in type(self.experiments).model_fields:
            axis = getattr(self.experiments, exp_name).axis
            if axis not in self.axes:
                errors.append((f"experiments.{exp_name}.axis", f"{axis!r} is not a configured axis "
                                                               f"({', '.join(self.axes)})"))
        lc = self.loop
        if lc.helper_cpus is not None:
            if lc.cpus is None:
                errors.append(("loop.helper_cpus", "needs loop.cpus: the helper threads are kept off the loop's CPUs"))
            elif set(lc.helper_cpus) & set(lc.cpus):
                errors.append(("loop.helper_cpus", f"shares CPUs {sorted(set(lc.helper_cpus) & set(lc.cpus))} with "
                                                   "loop.cpus: the loop's CPUs are its own"))
        dt = self.sample_period_s
        if self.loop.busy_wait_s >= dt:
            errors.append(("loop.busy_wait_s", f"must be shorter than sample_period_s ({dt:g} s)"))
        row_bytes = 8 * row_width(len(self.axes))  # float64 values, from the tick's own pin table
        if self.loop.telemetry_rows * row_bytes > _TELEMETRY_RING_MAX_BYTES:
            errors.append(("loop.telemetry_rows",
                           f"{self.loop.telemetry_rows} rows of {row_bytes} bytes ({len(self.axes)} axes) need "
                           f"{self.loop.telemetry_rows * row_bytes / 2**20:.0f} MiB of locked memory, more than "
                           f"{_TELEMETRY_RING_MAX_BYTES >> 20} MiB (at most "
                           f"{_TELEMETRY_RING_MAX_BYTES // row_bytes} rows)"))
        margin = self.targets.soft_limit_margin_m
        for name, ax in self.axes.items():
            base = f"axes.{name}"
            lim, sf = ax.limits, ax.safety
            if 2 * margin >= lim.soft_max_m - lim.soft_min_m:
                errors.append(("targets.soft_limit_margin_m",
                               f"{margin:g} m on both sides leaves no range for targets on axis {name} (soft limits "
                               f"{lim.soft_min_m:g}..{lim.soft_max_m:g} m)"))
            # In real time a sample may come one period late without being stale.
            if sf.stale_timeout_s < 2 * dt:
                errors.append((f"{base}.safety.stale_timeout_s",
                               f"must be at least two sample periods ({2 * dt:g} s), or every late sample is stale"))
            if sf.valve_saturation_time_s < dt:
                errors.append((f"{base}.safety.valve_saturation_time_s",
                               f"must be at least one sample period ({dt:g} s)"))
            if ax.observer.max_gap_s < dt:
                errors.append((f"{base}.observer.max_gap_s", f"must be at least one sample period ({dt:g} s)"))
            if self.targets.in_position_tolerance_m >= sf.following_error_m:
                errors.append(("targets.in_position_tolerance_m",
                               f"must be below axes.{name}.safety.following_error_m ({sf.following_error_m:g} m): "
                               "an axis outside the following-error window is not in position"))
            c, tol = ax.controller, self.targets.in_position_tolerance_m
            if 0.0 < c.rest_verify_s < 5.0 * dt:
                errors.append((f"{base}.controller.rest_verify_s",
                               f"must be 0 (off) or at least 5 sample periods ({5.0 * dt:g} s): a push must have "
                               "had time to move a free rod a count before it is probed"))
            if c.breakaway_ramp_mA_per_s > 0.0 and c.breakaway_engage_m >= tol:
                errors.append((f"{base}.controller.breakaway_engage_m",
                               f"must be below targets.in_position_tolerance_m ({tol:g} m): the ramp must land "
                               "the rod inside the tolerance, not at its edge"))
        _cross(errors)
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


def _errors(exc: ValidationError) -> list[tuple[str, str]]:
    """pydantic's errors as (dotted path, reason); a cross-field error (``_cross``) carries the
    path of the field it blames, relative to the model that raised it."""
    out = []
    for e in exc.errors():
        loc, msg = tuple(e["loc"]), str(e["msg"]).removeprefix("Value error, ")
        if msg.startswith(_CROSS_TAG):
            for line in msg.split("\n"):
                rel, _, reason = line.removeprefix(_CROSS_TAG).partition(": ")
                out.append((_format_loc(loc + tuple(rel.split("."))), reason))
        else:
            out.append((_format_loc(loc), msg))
    return out


def parse_config(data: Mapping[str, Any], source: str = "<dict>") -> DaemonConfig:
    try:
        return DaemonConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(source, _errors(exc)) from None


def validate_hal(cfg: DaemonConfig) -> list[tuple[str, str]]:
    """The HAL backend's own checks of ``hal.options`` (node ids, unknown options, bus load,
    scaling, ...), without opening anything: the same code the backend runs when it is created
    (``HalBackend.validate_options``), so ``check-config`` and ``run`` refuse the same things."""
    import hal

    try:
        cls = hal.backend_class(cfg.hal.backend)
    except hal.HalConfigError as err:
        return [("hal.backend", str(err))]
    except ImportError as err:  # the backend's module exists but one of its own imports is missing
        return [("hal.backend", f"backend {cfg.hal.backend!r} cannot be loaded: {err}")]
    return cls.validate_options(tuple(cfg.axes), cfg.hal.options, cfg.sample_period_s)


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
    """Load and validate ``path`` (default: the first of ``$HYDROTRACK_CONFIG``,
    /etc/hydrotrack/hydrotrack.toml, the packaged default; see daemon/config_locate.py), then ``overrides``."""
    p = Path(path) if path is not None else config_locate.locate_config().path
    try:
        with p.open("rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(str(p), [("(file)", "no such file")]) from None
    except OSError as err:  # a directory, no permission, ...: said as a config error, not a traceback
        raise ConfigError(str(p), [("(file)", err.strerror or str(err))]) from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(str(p), [("(syntax)", str(exc))]) from None
    if overrides:
        data = apply_overrides(data, overrides, str(p))
    _files_beside(data, p.parent)
    return parse_config(data, str(p))


#: Config fields that name a file: a relative path is taken beside the config file that names it, so
#: a config and its Zenoh JSON5 can move together (the packaged example, /etc/hydrotrack).
_RELATIVE_FILES = (("zenoh", "config_file"), ("zenoh", "client_config_file"))


def _files_beside(data: dict[str, Any], base: Path) -> None:
    for section, key in _RELATIVE_FILES:
        sec = data.get(section)
        if not isinstance(sec, dict):
            continue
        value = sec.get(key)
        if isinstance(value, str) and value and not Path(value).is_absolute():
            sec[key] = str(base / value)
