"""A discrete linear model of one axis's closed loop (analysis; ``hydrotrack tune`` and the gain search).

Built from the plant's own equations, linearised by the plant (``plant_emulator.linear``), and the
daemon's own control code, linearised here term by term:

    plant (valve, cylinder, oil, friction, 200 Hz RC filters)  --ZOH over one sample period-->
    measurement y[k] = (x, p_h filtered, p_r filtered) at t_k           (sensors: no quantisation)
    F_a = p_h A_h - p_r A_r with the *daemon's* areas (eq. 1, ``AxisControl.step``)
    observer (``CombinedObserver.update`` at the nominal sample period, its step caps included; a
    late sample's longer step is outside a model of uniform sampling, and is ramp-exact):
        velocity filter  v_hat = g_v (x - x_f),  x_f += g_v dt (x - x_f)
        Friedland-Park   linearised about its converged estimate (dz/dt = 0 there, so w = 0)
        acceleration     acc_hat = (1 - lam) w, lam = max(0, 1 - |v0|/D_v)
    control law (``TrackingController.compute``) on deviations from the reference:
        i = -(K1 + i_th/band) x - K2 v_hat - K3 acc_hat      (i_c of eq. 34 on its linear ramp)
          + friction_ff * sgn(v0) * a_hat                     (the friction feed-forward; the
                                                               v_d, a_d terms are references)
    loop delay: the computed current reaches the valve ``delay`` whole samples later.

At v0 = 0 the AFC's acceleration term is taken fully on (lam = 0) with the friction estimate held:
the static-friction blend of eq. 15 switches it off only while |v_hat| < D_v, and any hold oscillation
worth the name (a 0.1 mm ripple at 80 Hz is 0.05 m/s) lives above D_v. Certifying the law with the
blend would certify it because of a nonlinearity, like a deadband. In the desired-velocity mode of
i_c the law itself drops the K3 term while the reference rests (v_d = 0: a hold is a PD, whatever
the rod does), so there the v0 = 0 points are certified with K3 off, as the law runs.

Lockstep timing: the backend advances the plant over [t_k, t_k+1] with the current written after the
sample at t_k was read, so ``delay = 0`` is the zero-order hold alone; the real-time emulator adds
one or two samples.

Everything is numpy on small matrices (~15 states): microseconds per operating point.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from daemon.control.controllers import ControlGains
from daemon.control.observer import ObserverParams


def expm(m: np.ndarray) -> np.ndarray:
    """Matrix exponential: scaling and squaring with a degree-13 Pade approximant (Higham 2005).

    Here so the daemon needs no scipy at run time; tests check it against scipy.linalg.expm.
    """
    b = (64764752532480000.0, 32382376266240000.0, 7771770303897600.0, 1187353796428800.0,
         129060195264000.0, 10559470521600.0, 670442572800.0, 33522128640.0, 1323241920.0,
         40840800.0, 960960.0, 16380.0, 182.0, 1.0)
    norm = np.linalg.norm(m, 1)
    s = max(0, int(math.ceil(math.log2(norm / 5.371920351148152))) if norm > 0 else 0)
    a = m / (2.0 ** s)
    ident = np.eye(a.shape[0])
    a2 = a @ a
    a4 = a2 @ a2
    a6 = a4 @ a2
    u = a @ (a6 @ (b[13] * a6 + b[11] * a4 + b[9] * a2) + b[7] * a6 + b[5] * a4 + b[3] * a2 + b[1] * ident)
    v = a6 @ (b[12] * a6 + b[10] * a4 + b[8] * a2) + b[6] * a6 + b[4] * a4 + b[2] * a2 + b[0] * ident
    r = np.linalg.solve(v - u, v + u)
    for _ in range(s):
        r = r @ r
    return r


def zoh(a: np.ndarray, b: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation: X[k+1] = Ad X[k] + Bd u[k]."""
    n = a.shape[0]
    m = np.zeros((n + 1, n + 1))
    m[:n, :n] = a * dt_s
    m[:n, n] = b * dt_s
    e = expm(m)
    return e[:n, :n], e[:n, n]


@dataclass(frozen=True, slots=True)
class LoopModel:
    """Discrete open loop cut at the valve input: s[k+1] = A s[k] + B u[k], i_computed[k] = C s[k].

    The closed loop is u = i_computed (A + B C); the return ratio is L(z) = -C (zI - A)^-1 B, so the
    characteristic equation is 1 + L(z) = 0 and the margins are read off L as usual.
    """

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    dt_s: float
    position_m: float
    velocity_m_per_s: float
    delay_samples: int
    state_names: tuple[str, ...]
    force_row: np.ndarray  # the plant's true actuator force p_h A_h - p_r A_r from the state
    pressure_rows: np.ndarray  # (2, m): p_h, p_r from the state

    @property
    def closed_loop(self) -> np.ndarray:
        return self.a + np.outer(self.b, self.c)

    def poles(self) -> np.ndarray:
        return np.linalg.eigvals(self.closed_loop)

    def modes(self, force_free_fraction: float = 0.05) -> list[tuple[complex, bool]]:
        """Closed-loop eigenvalues, each with a flag: True for a *pressure-level* mode.

        A single-rod cylinder at null has one mode no loop can move: both chamber pressures rising or
        falling together in the area ratio (p_h A_h = p_r A_r), so the force, hence the rod, does not
        change; only leakage and the orifices' flow-pressure coefficient let it decay (a few rad/s at
        rest). It is stable, but slow enough to sit above any pole-radius bound. It is recognised by
        its force: below ``force_free_fraction`` of what its head pressure alone would push.
        """
        w, vecs = np.linalg.eig(self.closed_loop)
        out = []
        for k in range(len(w)):
            v = vecs[:, k]
            p = np.abs(self.pressure_rows @ v)
            f = abs(self.force_row @ v)
            area = abs(self.force_row[self.pressure_rows[0].argmax()]) if p.max() > 0 else 1.0
            out.append((complex(w[k]), bool(p.max() > 0 and f < force_free_fraction * area * p.max())))
        return out

    def return_ratio(self, freqs_Hz: np.ndarray) -> np.ndarray:
        """L(e^{j w dt}) at ``freqs_Hz`` (complex)."""
        n = self.a.shape[0]
        out = np.empty(len(freqs_Hz), dtype=complex)
        ident = np.eye(n)
        for i, f in enumerate(freqs_Hz):
            z = np.exp(2j * math.pi * f * self.dt_s)
            out[i] = -self.c @ np.linalg.solve(z * ident - self.a, self.b)
        return out


def observer_linear_terms(obs: ObserverParams, velocity_m_per_s: float) -> dict[str, float]:
    """The observer's small-signal coefficients at steady speed v0 (see ``CombinedObserver.update``)."""
    dt = obs.sample_period_s
    gv = obs.velocity_gain_rad_s * dt
    if gv >= 1.0:  # the deadbeat cap: v_hat = (x - x_f)/dt, x_f = x
        gv, kv = 1.0, 1.0 / dt
    else:
        kv = obs.velocity_gain_rad_s
    speed = abs(velocity_m_per_s)
    mu = obs.friction_exponent
    sgn = math.copysign(1.0, velocity_m_per_s) if speed > 0.0 else 0.0
    sp = speed ** (mu - 1.0)
    step = min(obs.friction_gain * mu * sp / obs.mass_kg * dt, 1.0)
    lam = max(0.0, 1.0 - speed / obs.threshold_velocity_m_per_s) if speed > 0.0 else 0.0
    return {"filter_step": gv, "kv": kv, "sgn": sgn, "friction_step": step,
            "c1": obs.friction_gain * mu * sp * sgn,  # d(k |v|^mu)/dv
            "accel_weight": 1.0 - lam}


def loop_model(plant, gains: ControlGains, obs: ObserverParams, head_area_m2: float, rod_area_m2: float,
               delay_samples: int = 0) -> LoopModel:
    """Assemble the loop about ``plant.op`` (a ``plant_emulator.linear.LinearPlant``)."""
    dt = obs.sample_period_s
    ad, bd = zoh(plant.a, plant.b, dt)
    n = ad.shape[0]
    ix, ifh, ifr = (plant.index(s) for s in ("position_m", "p_head_filtered_Pa", "p_rod_filtered_Pa"))
    cx = np.zeros(n)
    cx[ix] = 1.0
    cf = np.zeros(n)
    cf[ifh], cf[ifr] = head_area_m2, -rod_area_m2
    v0 = plant.op.velocity_m_per_s
    t = observer_linear_terms(obs, v0)
    friction_state = t["sgn"] != 0.0  # at v0 = 0 the estimate is held (no state)
    d = int(delay_samples)
    if d < 0:
        raise ValueError("delay_samples must be >= 0")
    # state: plant (n) | x_f | [z of Friedland-Park] | delay line (d, oldest last)
    i_xf = n
    i_zf = n + 1 if friction_state else None
    i_d0 = n + (2 if friction_state else 1)
    m = i_d0 + d
    a = np.zeros((m, m))
    b = np.zeros(m)
    a[:n, :n] = ad
    if d == 0:
        b[:n] = bd
    else:
        a[:n, i_d0 + d - 1] = bd  # the oldest stored current drives the valve
        b[i_d0] = 1.0
        for j in range(1, d):
            a[i_d0 + j, i_d0 + j - 1] = 1.0
    # Observer rows, as functions of the state at k (the sample y[k] = C s[k]).
    e_x = np.zeros(m)  # err = x - x_f
    e_x[:n] = cx
    e_x[i_xf] = -1.0
    v_hat = t["kv"] * e_x
    a[i_xf] = t["filter_step"] * e_x
    a[i_xf, i_xf] += 1.0
    force = np.zeros(m)
    force[:n] = cf
    if friction_state:
        s, step, c1 = t["sgn"], t["friction_step"], t["c1"]
        zf = np.zeros(m)
        zf[i_zf] = 1.0
        # a_pre = z - c1 v_hat;  z+ = z + step (s F - a_pre);  a_post = z+ - c1 v_hat
        z_next = (1.0 - step) * zf + step * s * force + step * c1 * v_hat
        a[i_zf] = z_next
        a_post = z_next - c1 * v_hat
        w = (force - s * a_post) / obs.mass_kg
    else:
        w = force / obs.mass_kg
    acc = t["accel_weight"] * w if friction_state else w
    band = gains.deadband_error_band_m
    # i_c on the error is loop stiffness on its ramp; on the desired direction it is no loop term
    k_ic = gains.threshold_current_A / band if band > 0.0 and gains.deadband_on_error else 0.0
    pos = np.zeros(m)
    pos[:n] = cx
    k3 = gains.k3_A_per_m_per_s2 if v0 != 0.0 or gains.deadband_on_error else 0.0  # as the law (see above)
    c = -(gains.k1_A_per_m + k_ic) * pos - gains.k2_A_per_m_per_s * v_hat - k3 * acc
    # (with the desired-direction i_c the Coulomb share is (1 - lam(v0)) of it, v_d = v0 here)
    ff_share = 1.0 if gains.deadband_on_error else min(1.0, abs(v0) / gains.static_velocity_m_per_s)
    if friction_state and gains.friction_ff_A_per_N != 0.0 and ff_share > 0.0:
        # The friction feed-forward's a_hat (eq. 8) is an observer state, so it is in the loop: at
        # speed sgn_s(v_d) = sgn(v0) and the term adds friction_ff * sgn * a_hat (a_hat > 0 there).
        c = c + ff_share * gains.friction_ff_A_per_N * t["sgn"] * a_post
    names = tuple(plant.state_names) + ("x_f",) + (("friction_z",) if friction_state else ()) + tuple(
        f"delay_{j + 1}" for j in range(d))
    ip = [plant.index(s) for s in ("p_head_Pa", "p_rod_Pa")]
    prow = np.zeros((2, m))
    prow[0, ip[0]] = prow[1, ip[1]] = 1.0
    frow = plant.head_area_m2 * prow[0] - plant.rod_side_area_m2 * prow[1]
    return LoopModel(a, b, c, dt, plant.op.position_m, v0, d, names, frow, prow)


@dataclass(frozen=True, slots=True)
class Margins:
    gain_margin_dB: float  # smallest |gain change| to the boundary over the phase crossings (inf: none)
    gain_crossing_Hz: float  # where it is read, a phase crossing (nan: none)
    phase_margin_deg: float  # smallest |phase change| to the boundary over the gain crossings (inf: none)
    phase_crossing_Hz: float  # where it is read, a gain crossing


def frequency_grid(dt_s: float, n: int = 1500, f_min_Hz: float = 0.05) -> np.ndarray:
    """Log-spaced up to just below Nyquist."""
    return np.geomspace(f_min_Hz, 0.4999 / dt_s, n)


def margins(freqs_Hz: np.ndarray, ratio: np.ndarray) -> Margins:
    """Gain and phase margins of a return ratio L sampled on ``freqs_Hz`` (crossings interpolated).

    Phase crossing: L real negative (arg L = -180 deg); gain crossing: |L| = 1. With a resonance
    the curve crosses both several times and the classic signs lose their meaning, so each margin
    is a distance to the stability boundary: GM the smallest gain change, in dB either way, that
    puts a phase crossing on -1; PM the smallest phase change, in degrees either way, that puts a
    gain crossing on -1. Whether the loop is stable at all is the poles' business (the certificate).
    """
    mag = np.abs(ratio)
    ph = np.unwrap(np.angle(-ratio))  # arg(-L): 0 (mod 2 pi) at a phase crossing
    logf = np.log(freqs_Hz)
    logm = np.log(np.maximum(mag, 1e-300))
    gm, gm_f = math.inf, math.nan
    q = np.floor(ph / (2 * math.pi))
    for i in np.nonzero(q[:-1] != q[1:])[0]:
        target = 2 * math.pi * max(q[i], q[i + 1])
        f_ = (target - ph[i]) / (ph[i + 1] - ph[i])
        g = abs(20.0 * (logm[i] + f_ * (logm[i + 1] - logm[i])) / math.log(10.0))
        if abs(g) < abs(gm):
            gm, gm_f = g, math.exp(logf[i] + f_ * (logf[i + 1] - logf[i]))
    pm, pm_f = math.inf, math.nan
    above = mag >= 1.0
    for i in np.nonzero(above[:-1] != above[1:])[0]:
        f_ = -logm[i] / (logm[i + 1] - logm[i])
        p = abs(math.degrees(math.remainder(ph[i] + f_ * (ph[i + 1] - ph[i]), 2 * math.pi)))
        if abs(p) < abs(pm):
            pm, pm_f = p, math.exp(logf[i] + f_ * (logf[i + 1] - logf[i]))
    return Margins(gm, gm_f, pm, pm_f)
