"""The two control laws the paper compares (section VI-VII), with deadband correction and limiting.

Acceleration feedback (eqs. 24, 36):  i = K1*(x_d - x) + K2*(v_d - v_hat) + K3*(a_d - acc_hat) + i_c
PD baseline           (eq. 35):       i = K1*(x_d - x) + K2*(v_d - v_hat) + i_c
Deadband correction   (eq. 34):       i_c = i_th * sgn(x_d - x)

Our choice for eq. 34: the sign is smoothed to a linear ramp over +-``deadband_error_band_m`` so
that at rest, where the position error dithers by one sensor count, i_c does not chatter between
+-i_th. The band defaults to a few sensor counts. Output limiting: +- the valve's rated current
(the amplifier saturates there anyway; limiting here keeps the telemetry honest).

Feed-forward, the same for both laws (issue 14; designed by ``daemon.control.feedforward``): a
flow-controlled valve turns current into *velocity*, so the current that carries the reference is

    i_ff = (v_d + tau_v*a_d)/K_v + (M*a_d + a_hat*sgn_s(v_d))/(A*K_p)

with K_v the valve-and-cylinder velocity gain ((m/s)/A), tau_v its low-frequency lag (spool, oil
spring: the a_d term leads by it), A*K_p the blocked-rod force per ampere (the valve's pressure gain:
the extra current that holds the load pressure of an acceleration or of friction against the
flow-pressure coefficient), a_hat the combined observer's Coulomb estimate (eq. 8) and sgn_s a sign
smoothed over +-``friction_ff_velocity_m_per_s``. The sign is of the *desired* velocity, never of the
measured one, so the friction term puts no relay into the loop; a_hat moves at the observer's slow
pole. In gains: ``velocity_ff = 1/K_v``, ``accel_ff = tau_v/K_v + M/(A*K_p)``, ``friction_ff =
1/(A*K_p)``; all 0 reproduce eqs. 35-36 exactly.

Deadband correction, two ways (``deadband_on_error``), and a third at rest (``rest_deadzone_m``):

- on the error, eq. 34 as the paper has it: i_c = i_th*sat(e/band). Inside the band this is loop
  stiffness i_th/band on top of K1 (the certificate counts it), and outside it only ever less
  current than K1 + i_th/band would give: under a stiffness bound it cannot beat a plain K1.
- on the desired direction (our choice where the deadband is friction against the pressure gain):
  i_c = i_th*sgn_s(v_d) while |v_d| < D_v, blending into the Coulomb feed-forward above it, as
  eq. 15 blends static into sliding friction: lam = max(0, 1 - |v_d|/D_v),
  i_f = sgn_s(v_d)*(lam*i_th + (1 - lam)*a_hat/(A*K_p)). The breakaway current is supplied when the
  reference starts to move, from the reference, so it puts no relay and no stiffness into the loop;
  at rest (v_d = 0) it is 0.
- at rest, stuck short (``rest_deadzone_m`` > 0, desired-velocity mode only): with v_d = 0 and
  |e| > dz, i_c = i_th*sgn(e)*min(1, (|e| - dz)/dz). Zero within +-dz (one sensor count), so the
  small-signal loop is untouched; it breaks the rod away when K1 e alone is below the Coulomb current.
  It is latched off once |e| <= dz and re-armed by the next move or by |e| > ``REARM``*dz, so a
  reading that flickers by one count at a target between two counts does not switch it.
  The push never takes the total current past ``rest_current_cap_A`` (0.9 of the supervision's
  motion threshold, ``safety.motion_current_mA``): a rod held by static friction with a current the
  supervision must read as flow would trip its frozen-sensor check (``position_motion_mismatch``).

Gains are SI inside: A/m, A/(m/s), A/(m/s^2); the config speaks mA.
"""

from __future__ import annotations

from dataclasses import dataclass

from daemon.config import ControllerKind  # a value of the config's controller section; re-exported here

#: The at-rest push, once the rod has come within ``rest_deadzone_m``, stays off until the error exceeds
#: this many deadzones: the farthest a one-count flicker of the reading reaches from inside a one-count
#: deadzone (2 counts), so a rod that rests any farther off (the 50 um final-error budget) is pushed.
REARM = 2.0
_REARM_SLACK_M = 1e-9  # float rounding of a reading exactly REARM deadzones off is not a re-arm


@dataclass(slots=True, frozen=True)
class ControlGains:
    kind: ControllerKind
    k1_A_per_m: float
    k2_A_per_m_per_s: float
    k3_A_per_m_per_s2: float  # 0 for PD
    threshold_current_A: float  # i_th of eq. 34
    deadband_error_band_m: float
    current_limit_A: float
    velocity_ff_A_per_m_per_s: float = 0.0  # 1/K_v
    accel_ff_A_per_m_per_s2: float = 0.0  # tau_v/K_v + M/(A K_p) (+ K3 for a PD given the AFC's a_d term)
    friction_ff_A_per_N: float = 0.0  # 1/(A K_p)
    friction_ff_velocity_m_per_s: float = 1e-3  # sgn(v_d) smoothed over +-this
    deadband_on_error: bool = True  # True: eq. 34 on sgn(e); False: i_th on the desired direction (see above)
    static_velocity_m_per_s: float = 0.02  # D_v of that blend (the observer's eq. 15 threshold)
    rest_deadzone_m: float = 0.0  # > 0: at rest, i_th on sgn(e) beyond this error (see above); 0: off
    rest_current_cap_A: float = float("inf")  # the at-rest push never takes |i| past this (see above)


@dataclass(slots=True)
class TrackingController:
    """Evaluates one of the two laws; keeps its last terms for telemetry."""

    gains: ControlGains
    position_term_A: float = 0.0
    velocity_term_A: float = 0.0
    accel_term_A: float = 0.0
    deadband_term_A: float = 0.0
    feedforward_term_A: float = 0.0
    unlimited_current_A: float = 0.0
    current_A: float = 0.0
    saturated: bool = False
    rest_push_armed: bool = True  # the at-rest push may act (see REARM)

    def compute(self, x_d: float, v_d: float, a_d: float, x: float, v_hat: float, acc_hat: float,
                coulomb_param_N: float = 0.0) -> float:
        """``coulomb_param_N``: the observer's a_hat (eq. 8), used only by the friction feed-forward."""
        g = self.gains
        e = x_d - x
        self.position_term_A = g.k1_A_per_m * e
        self.velocity_term_A = g.k2_A_per_m_per_s * (v_d - v_hat)
        # K3 is 0 for the PD baseline, which then is exactly eq. 35. In a hold (v_d = 0; desired-velocity
        # mode of i_c) the AFC holds as the PD: a rod held by static friction has acc_hat = 0 by eq. 18
        # (lam = 1), but a one-count flicker of the reading gives v_hat = k_v*q = 10 mm/s, lam 0.5, and
        # acc_hat = (F_a - F_c_hat)/(2M), the static-friction force read as acceleration: K3 turned
        # each flicker into up to +-2.5 mA. (The certificate models this: ``loop_model``.)
        self.accel_term_A = g.k3_A_per_m_per_s2 * (a_d - acc_hat) if v_d != 0.0 or g.deadband_on_error else 0.0
        ff = g.velocity_ff_A_per_m_per_s * v_d + g.accel_ff_A_per_m_per_s2 * a_d
        sv = v_d / g.friction_ff_velocity_m_per_s
        if sv > 1.0:
            sv = 1.0
        elif sv < -1.0:
            sv = -1.0
        # a_hat < 0 is an observer transient, not friction
        i_slide = g.friction_ff_A_per_N * coulomb_param_N if coulomb_param_N > 0.0 else 0.0
        if g.deadband_on_error:
            band = g.deadband_error_band_m
            s = e / band if band > 0.0 else (1.0 if e > 0.0 else (-1.0 if e < 0.0 else 0.0))
            if s > 1.0:
                s = 1.0
            elif s < -1.0:
                s = -1.0
            self.deadband_term_A = g.threshold_current_A * s
            ff += i_slide * sv
        else:
            lam = 1.0 - abs(v_d) / g.static_velocity_m_per_s
            if lam < 0.0:
                lam = 0.0
            self.deadband_term_A = lam * g.threshold_current_A * sv
            ff += (1.0 - lam) * i_slide * sv
            dz = g.rest_deadzone_m
            if v_d != 0.0:
                self.rest_push_armed = True  # every move ends armed
            elif dz > 0.0:
                # At rest, stuck short of the target by more than the deadzone: the breakaway current
                # on the error's sign, ramped in over a second deadzone width. Zero within +-dz, so the
                # small-signal loop (the certificate's) is untouched. Once the rod has come within dz
                # the push is off until the error exceeds REARM*dz: a target between two sensor counts
                # leaves the reading flickering by one count, and a push that followed it switched
                # up to i_th (2 mA) per flicker, the hold's current out of its 1 mA budget.
                ae = e if e > 0.0 else -e
                if ae <= dz:
                    self.rest_push_armed = False
                elif ae > REARM * dz + _REARM_SLACK_M:
                    self.rest_push_armed = True
                r = (ae - dz) / dz if self.rest_push_armed else 0.0
                if r > 0.0:
                    if r > 1.0:
                        r = 1.0
                    push = g.threshold_current_A * r
                    rest = self.position_term_A + self.velocity_term_A + self.accel_term_A
                    room = g.rest_current_cap_A - (rest if e > 0.0 else -rest)
                    if push > room:
                        push = room if room > 0.0 else 0.0
                    self.deadband_term_A = push if e > 0.0 else -push
        self.feedforward_term_A = ff
        i = self.position_term_A + self.velocity_term_A + self.accel_term_A + self.deadband_term_A + ff
        self.unlimited_current_A = i
        lim = g.current_limit_A
        if i > lim:
            i, self.saturated = lim, True
        elif i < -lim:
            i, self.saturated = -lim, True
        else:
            self.saturated = False
        self.current_A = i
        return i
