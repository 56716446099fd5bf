"""Breakaway ramp: the current that frees a rod stuck short of its target by static friction.

Why it is needed. A flow-controlled valve makes force only through its pressure gain, so a rod held
by static friction F_s moves only once the current exceeds F_s/(A K_p) (plus the valve's play): the
breakaway current. At rest the law supplies K1 e + i_th (the rest push of eq. 34, ``controllers``).
With the shipped K1 (8.2 mA/mm) and i_th (2.04 mA, the nominal plant's breakaway) that is enough on
the nominal plant, but not where the breakaway is higher: new seals (friction x2, ~3.9 mA) or hot
oil (leakage x2.2: the pressure gain K_q/K_c smaller, 4.07-4.46 mA). There the rod sticks 175-225 um
short (K1 e + i_th = 3.5-3.9 mA), for ever: no in-position, the target never completes.

What it does (a gated integral of the error's sign, the textbook remedy for stiction on a servo
axis; a plain integral action in the law would be a pole at 1 the certificate would have to pay
for, and would wind up during every move):

- It grows at ``rate_A_per_s`` on the error's sign only while the reference is at rest (the
  trajectory has ended), the rod is still (|v_hat| < ``still_m_per_s``) and the error is beyond
  ``engage_m`` (inside the in-position tolerance): that is, only where the law alone has stopped
  short for good. The ramp finds the breakaway current of whatever machine it is on, per direction,
  without a model of it.
- While the rod moves (|v_hat| >= ``still_m_per_s``) it holds its level: on this plant a stuck rod
  frees itself a count at a time (the seals' pre-sliding spring lets go, K1 e falls by a count's
  worth, the rod sticks again), so the level that broke it away last is where the next climb starts.
- Once the error is inside ``engage_m`` it is bled off with time constant ``bleed_s``: the holding
  current falls back below breakaway, so the rod stays stuck where it landed and no stick-slip
  cycle starts (a steady error inside the tolerance is the goal; hunting around the target is
  worse). An error of the other sign zeroes it at once: it never pushes away from the target.
- Bounded: at most ``max_A`` extra, and never past ``cap_A`` in total (the controller's
  ``rest_current_cap_A``, 0.9 of the supervision's motion threshold ``safety.motion_current_mA``):
  a stuck rod at a current the frozen-sensor check (``position_motion_mismatch``) reads as flow
  would trip it. The worst certified variant breaks away at 4.46 mA, under the 4.95 mA cap; a
  machine stickier than that stays stuck with a steady error, never faults.
- It gives up, visibly. The ramp drives current into the band where the frozen-sensor check cannot
  tell a stuck rod from a moving one (a rod on the nominal plant breaks away at ~2 mA, on the hot
  oil's only at 4.46; the check counts flow beyond 5.5 mA). With a frozen position sensor the rod
  reads still however it moves, so the ramp would climb to its limit and hold the valve open there:
  a runaway the daemon does not see. So ``at_limit_s`` counts how long the ramp has been held at its
  limit (``max_A`` or the cap) with the rod still; past ``give_up_s`` the supervision faults the axis
  (``position_motion_mismatch``, daemon/runtime/safety.py): a stuck rod frees itself on the way up
  (the worst certified variant within ~0.2 s), so a rod still at the limit is a frozen sensor or a
  machine stickier than the ramp can free, and either needs a person.
- Reset on every new target (a move in progress zeroes it), and on enable and fault reset
  (``AxisControl.start``). It runs only inside the control step, which the loop calls only while
  the axis is controlled (ENABLED, MOVING): it cannot act while the axis is disabled or faulted.
- Visible: its current is in ``extra_A`` and in the commanded current the telemetry records.
- Outside the certificate: zero during moves and within ``engage_m`` of the target, so the
  small-signal loop the linear certificate models is untouched.

Per tick: a few float compares and one multiply; no allocation (plain float state, slots).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(slots=True)
class StickRecovery:
    rate_A_per_s: float = 0.0  # 0: off
    max_A: float = 0.0  # largest extra current
    engage_m: float = 1.0e-4  # ramps only beyond this error
    still_m_per_s: float = 2.0e-3  # the rod is still below this observed speed
    bleed_s: float = 0.01  # time constant of the bleed-off
    cap_A: float = float("inf")  # the total current the ramp never takes |i| past
    give_up_s: float = 0.2  # at its limit this long with the rod still: the supervision's fault
    extra_A: float = 0.0  # the extra current of the last tick (state)
    at_limit_s: float = 0.0  # how long the ramp has been held at its limit with the rod still (state)

    def reset(self) -> None:
        self.extra_A = 0.0
        self.at_limit_s = 0.0

    @property
    def gave_up(self) -> bool:
        return self.at_limit_s >= self.give_up_s

    def apply(self, i_A: float, error_m: float, ref_at_rest: bool, v_hat_m_per_s: float, dt_s: float) -> float:
        """The law's current ``i_A`` with the ramp added (and the ramp's state advanced one tick)."""
        if self.rate_A_per_s <= 0.0:
            return i_A
        x = self.extra_A
        if not ref_at_rest:
            self.extra_A = self.at_limit_s = 0.0  # a move in progress: the next stop starts from nothing
            return i_A
        if (error_m > 0.0 and x < 0.0) or (error_m < 0.0 and x > 0.0):
            x = 0.0  # the rod crossed the target: never push away from it
        e = error_m if error_m >= 0.0 else -error_m
        v = v_hat_m_per_s if v_hat_m_per_s >= 0.0 else -v_hat_m_per_s
        stuck = False
        if e > self.engage_m:
            # Stuck: grow. Moving (a creep of a count through pre-sliding, or a slip): hold, so the
            # next stick starts from the level that last broke the rod away (no climb from zero).
            if v < self.still_m_per_s:
                stuck = True
                x += self.rate_A_per_s * dt_s if error_m > 0.0 else -self.rate_A_per_s * dt_s
                if x > self.max_A:
                    x = self.max_A
                elif x < -self.max_A:
                    x = -self.max_A
        else:
            x -= x * (dt_s / self.bleed_s) if dt_s < self.bleed_s else x
        # The cap is on the total: the ramp only ever brings |i| up to cap_A, never past it.
        if x > 0.0:
            room = self.cap_A - i_A
            if x > room:
                x = room if room > 0.0 else 0.0
        elif x < 0.0:
            room = -self.cap_A - i_A
            if x < room:
                x = room if room < 0.0 else 0.0
        # Held at its limit (the largest extra, or the cap) while still: the time the supervision judges.
        at_limit = stuck and (x >= self.max_A or x <= -self.max_A or i_A + x >= self.cap_A or i_A + x <= -self.cap_A)
        self.at_limit_s = self.at_limit_s + dt_s if at_limit else 0.0
        self.extra_A = x
        return i_A + x
