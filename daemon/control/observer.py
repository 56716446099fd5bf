"""The combined observer of velocity, friction and acceleration (paper section IV, Figs. 4-6).

Three parts, discretised at the sample period as in the paper (section V):

1. Velocity filter (Fig. 5): v_hat = k_v*s/(s + k_v) * x, a first-order low-pass differentiator. At
   the sample period dt0 it is the paper's Euler step, x_f' = k_v*(x - x_f), v_hat = k_v*(x - x_f)
   with v_hat taken before x_f moves, which is exactly (eliminate x_f)
       v_hat[k] = (1 - g)*v_hat[k-1] + g*(x[k] - x[k-1])/dt0,    g = k_v*dt0:
   a low-pass of the finite difference whose pole 1 - g is the filter's decay per sample.
2. Friedland-Park Coulomb-friction observer with the mass included (eqs. 8-10):
   a_hat = z - k*|v|^mu,  z' = (k*mu*|v|^(mu-1)/M) * (F_a - a_hat*sgn v) * sgn v,
   F_c_hat = a_hat*sgn v,  w = (F_a - F_c_hat)/M.
   Its error obeys e' = -(k*mu/M)*|v|^(mu-1)*e (eq. 11), pole ~ -(k*mu/M)*mean|v|^(mu-1) (eq. 14);
   per sample, Euler: e[k] = (1 - g_f*dt0)*e[k-1], g_f = k*mu*|v|^(mu-1)/M.
3. Static friction near zero velocity (eq. 15, our interpolation, continuous at D_v):
   lam = max(0, 1 - |v_hat|/D_v),  F_net = lam*F_a + (1 - lam)*F_c_hat,
   acc_hat = (F_a - F_net)/M = (1 - lam)*w (eqs. 16-18).

Discretisation guard: Euler on e' = -g*e is stable for g*dt < 2 but alternates sign for g*dt > 1, so
the per-sample gain g*dt0 of both filters is capped at 1 (a deadbeat step). At the design point
(k_v = 400 rad/s, dt0 = 1 ms: g = 0.4) the cap is inactive; it only bites for an aggressive k.

Late or missing samples: each update integrates over the *measured* interval dt between the sample
timestamps (its decays capped at ``max_dt_s``), at the same decay per second as the nominal step: a per-sample
factor q = 1 - g becomes q**(dt/dt0). For the velocity filter that is the ramp-invariant step
       v_hat[k] = q**(dt/dt0)*v_hat[k-1] + (1 - q**(dt/dt0))*(x[k] - x[k-1])/dt,
exact for a constant velocity at any dt (a late sample is a longer ramp, not a faster one), and at
dt = dt0 the nominal step above, bit for bit in the algebra. (The earlier step, v_hat = k_v*(x -
x_f) with gain k_v*dt, took the extra travel of a late sample as velocity: +k_v*(dt - dt0) relative
error, a 2 ms sample read as 1.4 times the speed; the friction estimate a_hat = z - k|v|^mu
amplified that through k*mu*|v|^(mu-1), ~13 kN/(m/s) at 0.18 m/s, into acc_hat swings of 40-80 m/s^2
and the AFC's current into its limit.) A tick with no new sample (same ``seq``) is a *prediction*:
the estimates are held (velocity unchanged, friction state frozen) and ``stale_ticks`` counts up for
the safety layer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(slots=True, frozen=True)
class ObserverParams:
    mass_kg: float
    velocity_gain_rad_s: float  # k_v
    friction_gain: float  # k of eq. 8 (units N*(s/m)^mu)
    friction_exponent: float  # mu, 1 < mu < 2 (paper: 1.5)
    threshold_velocity_m_per_s: float  # D_v of eq. 15 (paper: 0.02 m/s)
    sample_period_s: float
    max_dt_s: float = 0.004  # beyond this a gap is a fault, not something to integrate over


@dataclass(slots=True)
class CombinedObserver:
    p: ObserverParams
    # State.
    filtered_position_m: float = 0.0  # x_f of the nominal (Euler) step, after the update
    last_position_m: float = 0.0  # x at the previous sample (the late step's finite difference)
    z: float = 0.0  # Friedland-Park internal state
    last_seq: int = -1
    last_t_s: float = 0.0
    stale_ticks: int = 0
    initialised: bool = False
    # Outputs, readable for telemetry.
    velocity_m_per_s: float = 0.0  # v_hat
    coulomb_param_N: float = 0.0  # a_hat (estimated Coulomb level, >= 0 when converged)
    coulomb_friction_N: float = 0.0  # F_c_hat = a_hat*sgn v_hat
    static_weight: float = 1.0  # lam of eq. 15
    net_friction_N: float = 0.0  # F_net_hat, eq. 16
    w_m_per_s2: float = 0.0  # eq. 9
    accel_m_per_s2: float = 0.0  # acc_hat, eq. 18
    applied_force_N: float = 0.0  # F_a used in the last update
    dt_used_s: float = 0.0  # the last update's sample interval (the decays integrate at most max_dt_s of it)

    def reset(self, position_m: float, t_s: float, seq: int, coulomb_param_N: float = 0.0) -> None:
        """Start at rest at ``position_m`` with a given friction estimate."""
        self.filtered_position_m = self.last_position_m = position_m
        self.velocity_m_per_s = 0.0
        self.last_seq, self.last_t_s, self.stale_ticks = seq, t_s, 0
        self.initialised = True
        self.set_friction_estimate(coulomb_param_N)
        self.static_weight, self.net_friction_N = 1.0, 0.0
        self.w_m_per_s2 = self.accel_m_per_s2 = 0.0

    def set_friction_estimate(self, coulomb_param_N: float) -> None:
        """Set a_hat now (eq. 8 solved for z), as in the paper's convergence test (Fig. 12)."""
        p = self.p
        self.z = coulomb_param_N + p.friction_gain * abs(self.velocity_m_per_s) ** p.friction_exponent
        self.coulomb_param_N = coulomb_param_N

    def update(self, position_m: float, applied_force_N: float, t_s: float, seq: int) -> None:
        """One observer step with the sample taken at ``t_s``."""
        if not self.initialised:
            self.reset(position_m, t_s, seq)
        if seq == self.last_seq:
            self.stale_ticks += 1
            return
        p = self.p
        dt0 = p.sample_period_s
        interval = t_s - self.last_t_s
        if not interval > 0.0:  # identical or reordered timestamp: treat as one nominal period
            interval = dt0
        dt = interval if interval <= p.max_dt_s else p.max_dt_s
        # r: the interval in nominal periods. Within 1 ppm of one period the nominal step runs (the
        # lockstep case, no exp/log on the tick); otherwise the same decay per second, q**r.
        r = dt / dt0
        nominal = 0.999999 < r < 1.000001
        self.stale_ticks = 0
        # The interval the sample closed, uncapped: what the finite difference used, and what a twin
        # observer fed from the telemetry rows needs to repeat this step exactly.
        self.last_seq, self.last_t_s, self.dt_used_s = seq, t_s, interval
        self.applied_force_N = applied_force_N

        # 1. Velocity filter (Fig. 5).
        kv = p.velocity_gain_rad_s
        gain = kv * dt0
        if gain > 1.0:
            gain = 1.0
        if nominal:
            # v_hat uses x_f *before* the update: k_v*(x - x_f) is the filter's derivative now.
            err = position_m - self.filtered_position_m
            v = err * kv if gain < 1.0 else err / dt
            self.filtered_position_m += gain * err
        else:
            # Ramp-invariant step over the measured interval (the finite difference over the true
            # interval, so a gap longer than max_dt_s still reads its mean speed).
            keep = (1.0 - gain) ** r if gain < 1.0 else 0.0
            v = keep * self.velocity_m_per_s + (1.0 - keep) * (position_m - self.last_position_m) / interval
            # x_f as the nominal step would have left it with this v_hat (x - x_f = (1 - g) v/k_v),
            # so the next nominal step continues from here.
            self.filtered_position_m = position_m - (1.0 - gain) * v / kv if gain < 1.0 else position_m
        self.last_position_m = position_m
        self.velocity_m_per_s = v

        # 2. Friedland-Park (eqs. 8-10). a_hat is computed from z and the current |v|.
        mu = p.friction_exponent
        speed = abs(v)
        sgn = 1.0 if v > 0.0 else (-1.0 if v < 0.0 else 0.0)
        speed_pow = speed ** (mu - 1.0)  # |v|^(mu-1); mu > 1 so this is 0 at rest
        a_hat = self.z - p.friction_gain * speed_pow * speed
        g = p.friction_gain * mu * speed_pow / p.mass_kg  # instantaneous error pole (eq. 11)
        step = g * (dt if nominal else dt0)
        if step > 1.0:
            step = 1.0
        elif not nominal and step > 0.0:
            step = 1.0 - (1.0 - step) ** r  # the same decay per second
        # z' = g*(F_a - a_hat*sgn v)*sgn v, Euler with the per-step gain g*dt capped at 1.
        self.z += step * (applied_force_N * sgn - a_hat * sgn * sgn)
        a_hat = self.z - p.friction_gain * speed_pow * speed
        self.coulomb_param_N = a_hat
        f_c = a_hat * sgn
        self.coulomb_friction_N = f_c
        w = (applied_force_N - f_c) / p.mass_kg

        # 3. Static friction interpolation (eqs. 15-18).
        lam = 1.0 - speed / p.threshold_velocity_m_per_s
        if lam < 0.0:
            lam = 0.0
        self.static_weight = lam
        self.net_friction_N = lam * applied_force_N + (1.0 - lam) * f_c
        self.w_m_per_s2 = w
        self.accel_m_per_s2 = (1.0 - lam) * w


def friction_pole_rad_s(friction_gain: float, exponent: float, mass_kg: float, speeds_m_per_s) -> float:
    """Eq. 14: the friction observer's approximate pole magnitude for a velocity profile."""
    vals = [abs(s) ** (exponent - 1.0) for s in speeds_m_per_s]
    mean = math.fsum(vals) / len(vals) if vals else 0.0
    return friction_gain * exponent * mean / mass_kg


def friction_decay(friction_gain: float, exponent: float, mass_kg: float, speeds_m_per_s, dt_s: float) -> list[float]:
    """Eq. 12: e(t)/e(0) = exp(-(k*mu/M) * integral |v|^(mu-1) dt), sampled at ``dt_s``."""
    out = []
    acc = 0.0
    c = friction_gain * exponent / mass_kg
    for s in speeds_m_per_s:
        out.append(math.exp(-c * acc))
        acc += abs(s) ** (exponent - 1.0) * dt_s
    return out
