"""Per-axis supervision, run every tick: each check returns a ``FaultCode`` (0 when healthy).

Two groups, because they apply in different states:

* ``check_sensors`` runs in every state, INIT included: a stale, implausible or out-of-range
  measurement is a fault whether or not the axis is controlled (a maintenance technician must see
  a broken transducer before anyone enables the axis).
* ``check_control`` runs only while the axis is controlled (ENABLED, MOVING): following error,
  valve saturation, and the valve amplifier going fail-safe on its own.

Time-filtered checks (pressure range, following error, saturation) remember when the condition
began on the loop's clock and fault when it has lasted longer than its configured time; the
others fault on the first sample that shows them, because the device itself flags them or no
physical motion explains them. On a fault, ``a`` and ``b`` hold the two values the message
template of ``faults.py`` needs; ``detail`` a device's own reason string. Nothing here allocates
beyond floats, and nothing formats strings.

Motion plausibility (``check_motion``, fault ``position_motion_mismatch``)
---------------------------------------------------------------------------
A frozen position sensor (or one that lags the rod) lets the loop drive the valve open while the
measured position stands still: the true rod runs away. A valve-and-sensor axis cannot see the rod
any other way, but the valve's flow and the chamber pressures say what the rod must be doing:

(a)+(c) *Commanded travel without a count.* Beyond the valve's motion threshold, flow goes
    somewhere: into the rod's motion, or (rod stalled) into compressing the oil, which drives the
    draining chamber to tank within milliseconds. So while the draining chamber (rod side when
    extending, i > 0; head side when retracting) holds at least ``p_d = stall_drain_pressure_Pa``,
    the rod is not stalled and moves at least ``v >= Kv_min * (|i| - i_m)``. The check integrates
    that least travel from the last change of the sensor by one count; more than
    ``frozen_travel_counts`` counts, with no count for ``frozen_time_s``, is the fault.
(b) *End-stop pattern mid-stroke.* One chamber at tank (below ``p_d``), the other towards supply
    (``pressure_sum_min_Pa`` or more): the rod is held against an end stop (or a load of that size),
    so the sensor must read within ``end_stop_zone_m`` of that end. Held for
    ``end_stop_pattern_time_s`` while it does not: the fault. This catches a runaway that (a) missed
    (currents under i_m, a drain pressure under p_d) once it reaches the stop, and the valve held
    open against it.

The thresholds, from the plant (plant_emulator/params.py, config/plant.toml) and the axis config:

* ``i_m = motion_current_mA = 5.5 mA``: below it a rod held by static friction may not move at all,
  the valve's flow passing through the cross-port bleed and the null leakage instead (config/
  plant.toml, docs/plant.md). That threshold is F_s / (A K_p) with the null pressure gain
  K_p = K_q / K_c (``plant_emulator/deadband.py``): 1.95 / 2.13 mA (extending / retracting) on the
  nominal plant, where the quasi-static test measures 2.03 / 2.23 mA; but the laminar leakage
  follows the oil's viscosity and the breakaway force the seals, so on the machines the gains are
  certified for (``plant_emulator/variants.py``) it reaches 4.08 mA with new seals (friction x2)
  and 4.46 mA with oil at 60 C (leakage x2.2). 5.5 mA is that worst case, 5 % more for the
  simulated-over-predicted, and 0.8 mA (about 6 mm/s of real flow) of margin. (It was 2.5 mA for
  the old lapped, nearly leak-free valve: there, and there only, a stuck rod near breakaway with
  the hot oil's threshold read as a frozen sensor.) The valve has no lap; its play is 0.18 mA.
* ``Kv_min = motion_flow_gain_m_per_s_per_A = 4.0 (m/s)/A``: eqs. 2-3 give the draining land's flow
  ``Q = K e sqrt(p_drain)`` with ``K = Q_rated / sqrt(dp_rated / 2) = 3.2e-4 / sqrt(3.5e6)
  = 1.71e-7 m^3/s/sqrt(Pa)`` and the opening ``e = |i| / i_rated``, 28.0 /A. At ``p_drain = p_d =
  1 MPa`` (laminar regularisation: 1 % less) the rod speed ``Q / A`` is 4.16 (m/s)/A with the head
  side draining (A_h = 1.140e-3 m^2, the worse of the two) and 5.0 with the rod side; rounded down
  to 4.0. A free rod drains at 3-3.7 MPa: its speed is 8-9 (m/s)/A, about 2.1 times what the check
  counts; the bleed's share at the friction's load pressure is inside the threshold above.
  (Re-derived 2026-12-16 for the recalibrated valve; 6.5 with the old rated flow of 5e-4 counted
  more travel than this valve gives at 1 MPa.)
* ``p_d = 1 MPa``: a free rod's draining chamber sits at 3.1 MPa (extending) or 3.7 MPa
  (retracting) with no load, and stays above 1 MPa up to an opposing load of ~5 kN (extending
  ``p_r = (Ps - F / A_h) / 2.29``, retracting ``p_h = 0.53 (Ps - F / A_r)``); friction and the
  inertia of the planned moves (<= 350 N + 22 kg * 6 m/s^2) are a tenth of that. At a stall it
  falls to tank within a few ms.
* ``frozen_travel_counts = 8`` (0.2 mm): a rod held by static friction absorbs flow into oil
  compression until the force has changed by up to 2 F_s = 700 N; at the softest point (mid-stroke)
  the hydraulic stiffness ``beta (A_h^2 / V_h + A_r^2 / V_r)`` is 8.4e6 N/m, so 83 um (3.3 counts)
  of commanded travel can pass before a count moves. 8 counts leave 2.4 times that.
* ``frozen_time_s = 10 ms``: a current step shows in the sensor only after the command's transport
  (1-2 samples on the emulator and CAN paths), the spool's lag (120 Hz, zeta 0.7: 1.9 ms) and the
  breakaway above: ~4-5 ms; until then no count is no evidence. At a reversal (the AFC limit
  cycle, +-1.3 mm at 16 Hz) the reading dwells within one count for ~4 ms while the current
  already drives the other way, and the flow goes into stopping the mass: the travel alone then
  exceeds its threshold (up to 1.9 times with a 60 kg payload), the time does not.
* ``end_stop_pattern_time_s = 50 ms``: normal moves show the pattern (a chamber under p_d, the
  other over 4 MPa) for at most 12 ms (AFC, 60 kg payload, real time); by the time (b) matters the
  rod is at its stop and travels no further, so the longer filter costs no travel.

Measured worst ratios over normal moves (``python -m bench supervision``, 2026-12-16, the
recalibrated plant and the designed gains): frozen check 0.22 of its threshold (AFC, 60 kg payload,
real time), PD 0.13; end-stop pattern 0 ms of 50 ms. (With the old 2.5 mA and 6.5 (m/s)/A on this
plant: 0.63, and a stuck rod near breakaway tripped it in a real-time run.)

Detection bound (stated in faults.py, ``MOTION_MISMATCH_*``): with |i| beyond i_m by dI, the fault
comes after ``max(frozen_time_s, frozen_travel / (Kv_min dI))`` of sample time, the 10 ms floor
for dI >= 5 mA (0.2 mm / (4.0 (m/s)/A * 5 mA)), then one sample to reach the valve: 12 ms
nominal, asserted at 50 ms for this VM's scheduling. True-rod travel until the valve is safe, at
the fastest the rod can run (0.5 m/s, rated current, no load): 0.5 m/s * (10 ms + 2 samples of
transport + 4 ms for the 120 Hz spool to close) = 8.0 mm, plus the oil spring stopping the mass
(``v sqrt(M / k_h)`` = 0.5 * sqrt(22 / 8.4e6) = 0.8 mm), plus the flow gain the check under-counts
before the floor (2.2 * 0.2 mm = 0.4 mm): 9.2 mm, stated as 10 mm. A smaller dI detects later but
the rod is slower in proportion: at dI = 1 mA, 31 ms at ~20 mm/s, 0.6 mm.

The statistics are integrated in *sample* time, one new sample counting for at most one sample
period: a late loop, a stalled link or an emulated plant that steps once per SYNC (the CAN face)
makes them grow no faster than the plant can have moved; a missed sample only delays detection.
The tick cost is a few dozen float operations and no allocation.
"""

from __future__ import annotations

from daemon.config import AxisConfig
from daemon.control.axis import AxisControl
from daemon.runtime import faults as F
from daemon.runtime.faults import FaultCode
from hal import AxisCalibration, SensorSample

_NONE = int(FaultCode.NONE)
_STALE = int(FaultCode.SENSOR_STALE)
_IMPLAUSIBLE = int(FaultCode.SENSOR_IMPLAUSIBLE)
_SOFT_LIMIT = int(FaultCode.SOFT_LIMIT)
_FOLLOWING = int(FaultCode.FOLLOWING_ERROR)
_PRESSURE = int(FaultCode.PRESSURE_RANGE)
_SATURATED = int(FaultCode.VALVE_SATURATED)
_FAILSAFE = int(FaultCode.VALVE_FAILSAFE)
_DEVICE = int(FaultCode.HAL_DEVICE)
_MISMATCH = int(FaultCode.POSITION_MOTION_MISMATCH)
_RANGE_MARGIN_M = 0.010  # a reading this far outside the stroke is not a position at all
_MAX_GAP_PERIODS = 1.0   # a new sample counts as at most this many periods of motion (see check_motion)
_EPS_S = 1e-9            # sums of sample periods in float fall short of a whole time by ~1e-18 s per sample


class AxisSafety:
    __slots__ = ("stale_timeout_s", "max_speed_m_per_s", "jump_allowance_m", "x_min_m", "x_max_m",
                 "range_min_m", "range_max_m", "following_error_m", "following_error_time_s",
                 "p_min_Pa", "p_max_Pa", "p_sum_min_Pa", "pressure_time_s", "saturation_time_s",
                 "last_seq", "last_new_s", "prev_x_m", "prev_t_s", "have_prev",
                 "pressure_since_s", "pressure_ok_since_s", "pressure_why", "pressure_value",
                 "following_since_s", "saturated_since_s", "a", "b", "detail",
                 # motion plausibility: parameters
                 "m_current_A", "m_current_max_A", "m_gain_m_per_s_per_A", "m_drain_min_Pa",
                 "m_travel_max_m", "m_time_min_s", "m_count_m", "m_pattern_time_s", "m_end_lo_m",
                 "m_end_hi_m", "m_max_gap_s",
                 # motion plausibility: state
                 "m_ref_x_m", "m_travel_m", "m_still_s", "m_seq", "m_t_s", "m_current_prev_A",
                 "m_pattern_since_s", "peak_travel_ratio", "peak_trip_ratio", "peak_pattern_s")

    def __init__(self, cfg: AxisConfig, cal: AxisCalibration, sample_period_s: float = 0.001) -> None:
        s, lim = cfg.safety, cfg.limits
        self.stale_timeout_s = s.stale_timeout_s
        self.max_speed_m_per_s = s.max_speed_m_per_s
        self.jump_allowance_m = s.jump_allowance_counts * cal.position_resolution_m
        self.x_min_m = lim.soft_min_m - s.soft_limit_margin_m
        self.x_max_m = lim.soft_max_m + s.soft_limit_margin_m
        self.range_min_m = -_RANGE_MARGIN_M
        self.range_max_m = cfg.mechanics.stroke_m + _RANGE_MARGIN_M
        self.following_error_m = s.following_error_m
        self.following_error_time_s = s.following_error_time_s
        self.p_min_Pa, self.p_max_Pa, self.p_sum_min_Pa = s.pressure_min_Pa, s.pressure_max_Pa, s.pressure_sum_min_Pa
        self.pressure_time_s = s.pressure_fault_time_s
        self.saturation_time_s = s.valve_saturation_time_s
        self.m_current_A = s.motion_current_mA * 1e-3
        self.m_current_max_A = cfg.valve.rated_current_mA * 1e-3  # the spool's opening ends at its stops
        self.m_gain_m_per_s_per_A = s.motion_flow_gain_m_per_s_per_A
        self.m_drain_min_Pa = s.stall_drain_pressure_Pa
        self.m_travel_max_m = s.frozen_travel_counts * cal.position_resolution_m
        self.m_time_min_s = s.frozen_time_s - _EPS_S
        self.m_count_m = 0.5 * cal.position_resolution_m  # a change by one count (half a quantum: float-safe)
        self.m_pattern_time_s = s.end_stop_pattern_time_s - _EPS_S
        self.m_end_lo_m = s.end_stop_zone_m
        self.m_end_hi_m = cfg.mechanics.stroke_m - s.end_stop_zone_m
        self.m_max_gap_s = _MAX_GAP_PERIODS * sample_period_s
        # Largest ratio of each motion statistic to its fault threshold seen while controlled (benches,
        # tests: the false-trip margin of normal moves). Floats, one compare a tick.
        self.peak_travel_ratio = 0.0  # commanded travel / frozen travel, whatever the time
        self.peak_trip_ratio = 0.0    # min(travel ratio, still time / frozen_time_s): the fault at 1
        self.peak_pattern_s = 0.0     # longest end-stop pattern mid-stroke
        self.a = self.b = 0.0
        self.detail = ""
        self.pressure_since_s = -1.0
        self.pressure_ok_since_s = 0.0
        self.pressure_why = self.pressure_value = 0.0
        self.reset(0.0)

    def reset(self, t_s: float) -> None:
        """Forget history (start-up, fault reset): the next sample is judged on its own.

        The pressure evidence (how long the pressures have been in or out of range) is kept: it is
        maintained in every state, FAULT included (``observe``), and a reset is judged on it."""
        self.last_seq = -1
        self.last_new_s = t_s
        self.have_prev = False
        self.prev_x_m = self.prev_t_s = 0.0
        self.restart_control()

    def restart_control(self) -> None:
        """An axis just enabled: the control checks start afresh."""
        self.following_since_s = self.saturated_since_s = -1.0
        self.restart_motion()

    def restart_motion(self) -> None:
        self.m_ref_x_m = 0.0
        self.m_seq = -1           # no reference sample yet: the next new one becomes it
        self.m_t_s = 0.0
        self.m_travel_m = self.m_still_s = 0.0
        self.m_current_prev_A = 0.0
        self.m_pattern_since_s = -1.0

    def _fault(self, code: int, a: float, b: float) -> int:
        self.a, self.b = a, b
        return code

    def check_sensors(self, s: SensorSample, t_s: float) -> int:
        """Staleness, plausibility, pressure range and soft limits of the newest sample."""
        if s.seq == self.last_seq:
            age = t_s - self.last_new_s
            if age > self.stale_timeout_s:
                return self._fault(_STALE, age, self.stale_timeout_s)
            return _NONE  # judged already when it was new
        self.last_seq = s.seq
        self.last_new_s = t_s
        if s.device_fault:
            self.detail = s.device_fault
            return self._fault(_DEVICE, 0.0, 0.0)
        x = s.position_m
        if not s.position_valid:
            return self._fault(_IMPLAUSIBLE, F.IMPLAUSIBLE_INVALID, x)
        if x < self.range_min_m or x > self.range_max_m:
            return self._fault(_IMPLAUSIBLE, F.IMPLAUSIBLE_RANGE, x)
        if self.have_prev:
            dt = s.t_s - self.prev_t_s
            jump = x - self.prev_x_m
            if jump < 0.0:
                jump = -jump
            if jump > self.max_speed_m_per_s * (dt if dt > 0.0 else 0.0) + self.jump_allowance_m:
                return self._fault(_IMPLAUSIBLE, F.IMPLAUSIBLE_JUMP, jump)
        self.prev_x_m, self.prev_t_s, self.have_prev = x, s.t_s, True
        if not s.p_head_valid:
            return self._fault(_PRESSURE, F.PRESSURE_INVALID_HEAD, 0.0)
        if not s.p_rod_valid:
            return self._fault(_PRESSURE, F.PRESSURE_INVALID_ROD, 0.0)
        code = self._check_pressure_range(s.p_head_Pa, s.p_rod_Pa, t_s)
        if code:
            return code
        if x < self.x_min_m:
            return self._fault(_SOFT_LIMIT, x, self.x_min_m)
        if x > self.x_max_m:
            return self._fault(_SOFT_LIMIT, x, self.x_max_m)
        return _NONE

    def _check_pressure_range(self, p_h: float, p_r: float, t_s: float) -> int:
        if p_h < self.p_min_Pa or p_h > self.p_max_Pa:
            why, value = F.PRESSURE_OUT_HEAD, p_h
        elif p_r < self.p_min_Pa or p_r > self.p_max_Pa:
            why, value = F.PRESSURE_OUT_ROD, p_r
        elif p_h + p_r < self.p_sum_min_Pa:
            why, value = F.PRESSURE_SUPPLY_LOST, p_h + p_r
        else:
            self.pressure_since_s = -1.0
            if self.pressure_ok_since_s < 0.0:
                self.pressure_ok_since_s = t_s
            return _NONE
        self.pressure_ok_since_s = -1.0
        self.pressure_why, self.pressure_value = why, value
        if self.pressure_since_s < 0.0:
            self.pressure_since_s = t_s
        if t_s - self.pressure_since_s >= self.pressure_time_s:
            return self._fault(_PRESSURE, why, value)
        return _NONE

    def observe(self, s: SensorSample, t_s: float) -> None:
        """While the axis is in FAULT: keep the evidence a reset is judged on, fault nothing.

        Freshness (the newest sample's arrival) and the time-filtered pressure state run on as in
        ``check_sensors``, so a reset sees whether the pressures have been back in range for
        ``pressure_fault_time_s``, not just one sample's worth."""
        if s.seq == self.last_seq:
            return
        if t_s - self.last_new_s > self.stale_timeout_s:
            self.pressure_ok_since_s = -1.0  # a gap in the evidence: it starts again with this sample
        self.last_seq = s.seq
        self.last_new_s = t_s
        if s.p_head_valid and s.p_rod_valid:
            self._check_pressure_range(s.p_head_Pa, s.p_rod_Pa, t_s)
        else:
            self.pressure_ok_since_s = -1.0
            self.pressure_since_s = -1.0
            self.pressure_why = F.PRESSURE_INVALID_HEAD if not s.p_head_valid else F.PRESSURE_INVALID_ROD
            self.pressure_value = 0.0

    def check_reset(self, s: SensorSample, t_s: float) -> int:
        """May a FAULT be reset now? 0, or the code of the condition that persists (``a``/``b`` set).

        Judged on fresh evidence: a sample newer than the stale time-out, a position the sensor calls
        valid and in range, no device fault, and pressures in range for ``pressure_fault_time_s``
        (the same time filter the tick's check uses, kept up while in FAULT by ``observe``). Forgets
        the position history when it passes: the next sample is judged on its own."""
        self.observe(s, t_s)
        age = t_s - self.last_new_s
        if s.seq < 0 or age > self.stale_timeout_s:
            return self._fault(_STALE, age, self.stale_timeout_s)
        if self.pressure_ok_since_s < 0.0:
            return self._fault(_PRESSURE, self.pressure_why, self.pressure_value)
        if t_s - self.pressure_ok_since_s < self.pressure_time_s:
            # In range, but for less than the filter's time: not yet evidence that it cleared.
            return self._fault(_PRESSURE, F.PRESSURE_SETTLING, t_s - self.pressure_ok_since_s)
        self.reset(t_s)
        return self.check_sensors(s, t_s)  # this sample's pressures were judged in range just above

    def check_control(self, s: SensorSample, ctrl: AxisControl, t_s: float) -> int:
        """Following error, saturation, amplifier fail-safe: only while the axis is controlled."""
        if s.valve_failsafe:
            return self._fault(_FAILSAFE, 0.0, 0.0)
        e = ctrl.error_m
        if e < 0.0:
            e = -e
        if e > self.following_error_m:
            if self.following_since_s < 0.0:
                self.following_since_s = t_s
            if t_s - self.following_since_s >= self.following_error_time_s:
                return self._fault(_FOLLOWING, e, self.following_error_m)
        else:
            self.following_since_s = -1.0
        if ctrl.controller.saturated:
            if self.saturated_since_s < 0.0:
                self.saturated_since_s = t_s
            lasted = t_s - self.saturated_since_s
            if lasted >= self.saturation_time_s:
                return self._fault(_SATURATED, ctrl.current_A if ctrl.current_A > 0 else -ctrl.current_A, lasted)
        else:
            self.saturated_since_s = -1.0
        stick = ctrl.stick
        if stick.gave_up:  # daemon/control/stick_recovery.py: it gives up, visibly
            return self._fault(_MISMATCH, F.MISMATCH_RAMP_NO_MOTION, stick.extra_A)
        return self.check_motion(s, ctrl.current_A)

    def check_motion(self, s: SensorSample, current_A: float) -> int:
        """Motion plausibility (module docstring): commanded travel without a count, or an end-stop
        pressure pattern mid-stroke. ``current_A`` is this tick's command; the travel is judged on
        the one that acted on the plant since the previous sample."""
        i = self.m_current_prev_A
        self.m_current_prev_A = current_A
        seq = s.seq
        if seq == self.m_seq:
            return _NONE  # nothing new measured: no evidence either way
        x = s.position_m
        if self.m_seq < 0:
            self.m_seq, self.m_t_s, self.m_ref_x_m = seq, s.t_s, x
            return _NONE
        dt = s.t_s - self.m_t_s
        if dt > self.m_max_gap_s:
            dt = self.m_max_gap_s  # a gap: count one period, never more time than the plant may have had
        elif dt < 0.0:
            dt = 0.0
        self.m_seq, self.m_t_s = seq, s.t_s
        p_h, p_r = s.p_head_Pa, s.p_rod_Pa
        # (b) end-stop pattern: one chamber at tank, the other towards supply, not at that end.
        pattern = False
        if p_r < self.m_drain_min_Pa and p_h >= self.p_sum_min_Pa:
            pattern = x < self.m_end_hi_m   # pushed towards the extended end (x = stroke)
        elif p_h < self.m_drain_min_Pa and p_r >= self.p_sum_min_Pa:
            pattern = x > self.m_end_lo_m   # pushed towards the retracted end (x = 0)
        if pattern:
            if self.m_pattern_since_s < 0.0:
                self.m_pattern_since_s = s.t_s
            lasted = s.t_s - self.m_pattern_since_s
            if lasted > self.peak_pattern_s:
                self.peak_pattern_s = lasted
            if lasted >= self.m_pattern_time_s:
                return self._fault(_MISMATCH, F.MISMATCH_END_STOP_EXTENDED if p_h > p_r
                                   else F.MISMATCH_END_STOP_RETRACTED, x)
        else:
            self.m_pattern_since_s = -1.0
        # (a)+(c) travel the valve's flow must have caused, since the sensor last moved by a count.
        d = x - self.m_ref_x_m
        if d >= self.m_count_m or d <= -self.m_count_m:
            self.m_ref_x_m = x
            self.m_travel_m = self.m_still_s = 0.0
            return _NONE
        self.m_still_s += dt
        if i > 0.0:
            mag, p_drain = i, p_r
        else:
            mag, p_drain = -i, p_h
        if mag > self.m_current_max_A:
            mag = self.m_current_max_A
        excess = mag - self.m_current_A
        if excess > 0.0 and p_drain >= self.m_drain_min_Pa:
            step = self.m_gain_m_per_s_per_A * excess * dt
            self.m_travel_m += step if i > 0.0 else -step
        travel = self.m_travel_m if self.m_travel_m >= 0.0 else -self.m_travel_m
        ratio = travel / self.m_travel_max_m
        if ratio > self.peak_travel_ratio:
            self.peak_travel_ratio = ratio
        still = self.m_still_s / self.m_time_min_s
        if still < ratio:
            ratio = still
        if ratio > self.peak_trip_ratio:
            self.peak_trip_ratio = ratio
        if travel >= self.m_travel_max_m and self.m_still_s >= self.m_time_min_s:
            return self._fault(_MISMATCH, F.MISMATCH_FROZEN, self.m_travel_m)
        return _NONE
