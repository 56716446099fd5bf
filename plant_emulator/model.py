"""One axis of the manipulator: servovalve + single-rod cylinder + load + LuGre friction + sensors.

State (9 floats, SI): position x, velocity v, head and rod pressures p_h, p_r (gauge), spool position
x_s (normalised) and rate, LuGre bristle deflection z, the two RC-filtered pressures seen by the ADC.

Per sample: the current is held (zero-order hold) and the torque-motor play is updated once; the
state is integrated by classical RK4 with ``substeps_per_sample`` equal sub-steps; the friction
variation is updated at the sample boundary. ``derivatives()`` is the exact same right-hand side the
integrator uses (for the stiff reference check).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hal.calibration import AxisCalibration
from plant_emulator import cylinder as cyl
from plant_emulator.friction import FrictionVariation, lugre
from plant_emulator.params import PlantParams
from plant_emulator.sensors import Measurement, SensorModel, rc_filter_rate_rad_s
from plant_emulator.valve import effective_opening, null_leakage_split, play, port_flows

STATE_NAMES = ("position_m", "velocity_m_per_s", "p_head_Pa", "p_rod_Pa", "spool", "spool_rate_per_s",
               "bristle_m", "p_head_filtered_Pa", "p_rod_filtered_Pa")
N_STATE = len(STATE_NAMES)


def _seed_streams(seed: int) -> tuple[np.random.Generator, np.random.Generator]:
    """Independent streams for friction variation and sensor noise (measuring never shifts friction)."""
    friction_ss, noise_ss = np.random.SeedSequence(seed).spawn(2)
    return np.random.default_rng(friction_ss), np.random.default_rng(noise_ss)


class AxisPlant:
    """The emulated truth of one axis. ``step(current_A, dt_s)``, ``measure()``, truth attributes."""

    def __init__(
        self, params: PlantParams, seed: int | None = None, initial_position_m: float | None = None
    ) -> None:
        self.params = params
        p = params
        self.seed = p.seed if seed is None else int(seed)
        # --- constants, as plain floats -------------------------------------------------------
        self._a_h, self._a_r = cyl.areas_m2(p.cylinder.bore_diameter_m, p.cylinder.rod_diameter_m)
        self._L = p.cylinder.stroke_m
        self._vh0 = p.cylinder.dead_volume_head_m3
        self._vr0 = p.cylinder.dead_volume_rod_m3
        self._beta = p.oil.bulk_modulus_Pa
        self._ps = p.oil.supply_pressure_Pa
        self._pt = p.oil.tank_pressure_Pa
        self._p_floor = p.oil.cavitation_floor_Pa
        self._p_ceil = p.oil.relief_pressure_Pa
        self._m = p.load.moving_mass_kg
        self._inv_m = 1.0 / self._m
        v = p.valve
        self._i_rated = v.rated_current_A
        self._inv_i_rated = 1.0 / v.rated_current_A
        self._play_A = v.hysteresis_fraction * v.rated_current_A
        self._lap = v.lap_fraction
        self._inv_open = 1.0 / (1.0 - v.lap_fraction)
        self._k = v.flow_coefficient_m3_per_s_per_sqrtPa
        self._pt2 = v.laminar_transition_Pa**2
        w = v.spool_natural_frequency_rad_s
        self._w2 = w * w
        self._2zw = 2.0 * v.spool_damping_ratio * w
        lk = p.leakage
        c2 = 2.0 * lk.valve_null_m3_per_s_per_Pa  # both lands of one port
        phi = null_leakage_split(self._a_h, self._a_r, self._ps, self._pt, lk.null_bias_adjusted,
                                 lk.cross_port_m3_per_s_per_Pa / c2 if c2 > 0.0 else 0.0)
        self._cn_sh, self._cn_ht = c2 * phi, c2 * (1.0 - phi)  # supply->head, head->tank
        self._cn_sr, self._cn_rt = c2 * (1.0 - phi), c2 * phi  # supply->rod,  rod->tank
        self._c_leak = lk.cross_port_m3_per_s_per_Pa
        f = p.friction
        self._s0 = f.bristle_stiffness_N_per_m
        self._s1 = f.bristle_damping_N_s_per_m
        self._s2 = f.viscous_N_s_per_m
        self._inv_vs = 1.0 / f.stribeck_velocity_m_per_s
        self._k_stop = p.end_stops.stiffness_N_per_m
        self._c_stop = p.end_stops.damping_N_s_per_m
        self._wf = rc_filter_rate_rad_s(p.sensors.pressure_filter_cutoff_Hz)
        self.substeps = p.integration.substeps_per_sample
        self.sample_period_s = p.sensors.sample_period_s
        # --- random streams, calibration, sensors ----------------------------------------------
        rng_friction, rng_noise = _seed_streams(self.seed)
        self.friction_variation = FrictionVariation(rng_friction, f.coulomb_N, f.static_N,
                                                    f.variation_fraction, f.reversal_velocity_m_per_s)
        s = p.sensors
        self.calibration = AxisCalibration(position_resolution_m=s.position_resolution_m,
                                           pressure_full_scale_Pa=s.pressure_full_scale_Pa,
                                           pressure_span_counts=s.pressure_span_counts)
        self._sensors = SensorModel(self.calibration, s.pressure_noise_counts, rng_noise, self._L)
        # --- initial state: at rest, at the null pressures, bristles relaxed ---------------------
        x0 = p.initial_position_m if initial_position_m is None else float(initial_position_m)
        if not 0.0 <= x0 <= self._L:
            raise ValueError(f"initial_position_m {x0} outside the stroke [0, {self._L}]")
        ph0, pr0 = self.null_pressures_Pa()
        self.state: list[float] = [x0, 0.0, ph0, pr0, 0.0, 0.0, 0.0, ph0, pr0]
        self.time_s = 0.0
        self.current_A = 0.0  # held command
        self.effective_current_A = 0.0  # after the torque-motor play

    # ----------------------------------------------------------------------------------------
    def null_pressures_Pa(self) -> tuple[float, float]:
        """Chamber pressures at rest with the spool inside its overlap (the leakage network's solution)."""
        a, b, c, d, cl = self._cn_sh, self._cn_ht, self._cn_sr, self._cn_rt, self._c_leak
        if a + b == 0.0 or c + d == 0.0:
            mid = 0.5 * (self._ps + self._pt)
            return mid, mid
        # (a + b + cl) ph - cl pr = a Ps + b Pt ;  -cl ph + (c + d + cl) pr = c Ps + d Pt
        m11, m12, m21, m22 = a + b + cl, -cl, -cl, c + d + cl
        r1 = a * self._ps + b * self._pt
        r2 = c * self._ps + d * self._pt
        det = m11 * m22 - m12 * m21
        return (r1 * m22 - m12 * r2) / det, (m11 * r2 - m21 * r1) / det

    def _rates(self, x: float, v: float, ph: float, pr: float, xs: float, vs: float, z: float,
               fh: float, fr: float, u: float):
        """Right-hand side; ``u`` = spool command (effective current / rated current)."""
        ps = self._ps
        pt = self._pt
        opening = effective_opening(xs, self._lap, self._inv_open)
        qh, qr = port_flows(opening, ph, pr, self._k, ps, pt, self._pt2)
        q_head_in = qh + self._cn_sh * (ps - ph) - self._cn_ht * (ph - pt)
        q_rod_in = -qr + self._cn_sr * (ps - pr) - self._cn_rt * (pr - pt)
        q_leak = self._c_leak * (ph - pr)
        dph, dpr = cyl.continuity(x, v, q_head_in, q_rod_in, q_leak, self._beta, self._L,
                                  self._a_h, self._a_r, self._vh0, self._vr0)
        dph = cyl.pressure_rate(ph, dph, self._p_floor, self._p_ceil)
        dpr = cyl.pressure_rate(pr, dpr, self._p_floor, self._p_ceil)
        fv = self.friction_variation
        ff, dz = lugre(v, z, fv.coulomb_N, fv.static_N, self._inv_vs, self._s0, self._s1, self._s2)
        fs = cyl.end_stop_force_N(x, v, self._L, self._k_stop, self._c_stop)
        acc = (ph * self._a_h - pr * self._a_r - ff + fs) * self._inv_m
        wf = self._wf
        return (v, acc, dph, dpr, vs, self._w2 * (u - xs) - self._2zw * vs, dz,
                wf * (ph - fh), wf * (pr - fr))

    def spool_command(self, current_A: float) -> float:
        """Spool command for ``current_A`` given the present play state (does not update it)."""
        return play(self.effective_current_A, current_A, self._play_A) * self._inv_i_rated

    def derivatives(self, t: float, state: Sequence[float], current_A: float) -> np.ndarray:
        """d(state)/dt; the same physics as ``step`` (numpy-friendly, for solve_ivp)."""
        del t
        x, v, ph, pr, xs, vs, z, fh, fr = (float(a) for a in state)
        return np.array(self._rates(x, v, ph, pr, xs, vs, z, fh, fr, self.spool_command(float(current_A))))

    # ----------------------------------------------------------------------------------------
    @property
    def supply_pressure_Pa(self) -> float:
        """Supply pressure now; settable at run time (the emulator's supply-loss fault)."""
        return self._ps

    @supply_pressure_Pa.setter
    def supply_pressure_Pa(self, value_Pa: float) -> None:
        self._ps = float(value_Pa)

    def step(self, current_A: float, dt_s: float | None = None) -> None:
        """Advance ``dt_s`` (default: one sample period) holding ``current_A``."""
        dt = self.sample_period_s if dt_s is None else float(dt_s)
        u = self.hold_current(current_A)
        n = self.substeps
        h = dt / n
        h2 = 0.5 * h
        h6 = h / 6.0
        rates = self._rates
        p_lo = self._p_floor
        p_hi = self._p_ceil
        x, v, ph, pr, xs, vs, z, fh, fr = self.state
        for _ in range(n):
            k1 = rates(x, v, ph, pr, xs, vs, z, fh, fr, u)
            k2 = rates(x + h2 * k1[0], v + h2 * k1[1], ph + h2 * k1[2], pr + h2 * k1[3], xs + h2 * k1[4],
                       vs + h2 * k1[5], z + h2 * k1[6], fh + h2 * k1[7], fr + h2 * k1[8], u)
            k3 = rates(x + h2 * k2[0], v + h2 * k2[1], ph + h2 * k2[2], pr + h2 * k2[3], xs + h2 * k2[4],
                       vs + h2 * k2[5], z + h2 * k2[6], fh + h2 * k2[7], fr + h2 * k2[8], u)
            k4 = rates(x + h * k3[0], v + h * k3[1], ph + h * k3[2], pr + h * k3[3], xs + h * k3[4],
                       vs + h * k3[5], z + h * k3[6], fh + h * k3[7], fr + h * k3[8], u)
            x += h6 * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0])
            v += h6 * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1])
            ph += h6 * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2])
            pr += h6 * (k1[3] + 2.0 * (k2[3] + k3[3]) + k4[3])
            xs += h6 * (k1[4] + 2.0 * (k2[4] + k3[4]) + k4[4])
            vs += h6 * (k1[5] + 2.0 * (k2[5] + k3[5]) + k4[5])
            z += h6 * (k1[6] + 2.0 * (k2[6] + k3[6]) + k4[6])
            fh += h6 * (k1[7] + 2.0 * (k2[7] + k3[7]) + k4[7])
            fr += h6 * (k1[8] + 2.0 * (k2[8] + k3[8]) + k4[8])
            # the discrete counterpart of the rate limits in ``_rates``: a sub-step cannot carry a
            # chamber past the cavitation floor or the relief pressure (inactive in normal operation)
            if ph < p_lo:
                ph = p_lo
            elif ph > p_hi:
                ph = p_hi
            if pr < p_lo:
                pr = p_lo
            elif pr > p_hi:
                pr = p_hi
        self.state = [x, v, ph, pr, xs, vs, z, fh, fr]
        self.finish_sample(dt)

    def hold_current(self, current_A: float) -> float:
        """Start of a sample: latch the command (ZOH), update the torque-motor play once.
        Returns the spool command held over the sample. (``step`` = this + RK4 + ``finish_sample``.)"""
        i = float(current_A)
        self.current_A = i
        self.effective_current_A = play(self.effective_current_A, i, self._play_A)
        return self.effective_current_A * self._inv_i_rated

    def finish_sample(self, dt_s: float) -> None:
        """End of a sample: advance the clock, track reversals (friction redraw between samples)."""
        self.time_s += dt_s
        self.friction_variation.update(self.state[1])

    def set_state(self, state: Sequence[float]) -> None:
        """Overwrite the continuous state (tests, reference comparisons)."""
        if len(state) != N_STATE:
            raise ValueError(f"state needs {N_STATE} values {STATE_NAMES}")
        self.state = [float(a) for a in state]

    def measure(self) -> Measurement:
        """Sample the devices now: fills and returns the same preallocated ``Measurement``."""
        s = self.state
        return self._sensors.measure(s[0], s[7], s[8])

    @property
    def measurement(self) -> Measurement:
        return self._sensors.measurement

    # --- truth ------------------------------------------------------------------------------
    @property
    def position_m(self) -> float:
        return self.state[0]

    @property
    def velocity_m_per_s(self) -> float:
        return self.state[1]

    @property
    def p_head_Pa(self) -> float:
        return self.state[2]

    @property
    def p_rod_Pa(self) -> float:
        return self.state[3]

    @property
    def spool(self) -> float:
        return self.state[4]

    @property
    def bristle_m(self) -> float:
        return self.state[6]

    @property
    def p_head_filtered_Pa(self) -> float:
        return self.state[7]

    @property
    def p_rod_filtered_Pa(self) -> float:
        return self.state[8]

    @property
    def applied_force_N(self) -> float:
        """F_a = p_h A_h - p_r A_r."""
        return self.state[2] * self._a_h - self.state[3] * self._a_r

    @property
    def friction_N(self) -> float:
        s = self.state
        fv = self.friction_variation
        return lugre(s[1], s[6], fv.coulomb_N, fv.static_N, self._inv_vs, self._s0, self._s1, self._s2)[0]

    @property
    def end_stop_force_N(self) -> float:
        s = self.state
        return cyl.end_stop_force_N(s[0], s[1], self._L, self._k_stop, self._c_stop)

    @property
    def acceleration_m_per_s2(self) -> float:
        x, v, ph, pr, xs, vs, z, fh, fr = self.state
        return self._rates(x, v, ph, pr, xs, vs, z, fh, fr, self.effective_current_A * self._inv_i_rated)[1]

    @property
    def head_area_m2(self) -> float:
        return self._a_h

    @property
    def rod_side_area_m2(self) -> float:
        return self._a_r

    @property
    def rated_current_A(self) -> float:
        return self._i_rated

    def hydraulic_natural_frequency_rad_s(self, position_m: float | None = None) -> float:
        """Oil-spring natural frequency at ``position_m`` (default: mid-stroke)."""
        x = 0.5 * self._L if position_m is None else position_m
        return cyl.hydraulic_natural_frequency_rad_s(x, self._L, self._a_h, self._a_r, self._vh0, self._vr0,
                                                     self._beta, self._m)


__all__ = ["AxisPlant", "Measurement", "N_STATE", "STATE_NAMES"]
