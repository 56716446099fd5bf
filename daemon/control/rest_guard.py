"""At rest, no current that could move the rod is held without the sensor showing it is alive.

Why. At rest, short of the target, the law pushes: i_th + K1 e (the rest push, ``controllers``) and,
beyond 3 counts, the breakaway ramp (``stick_recovery``). Where the rod is stuck that current does
nothing; where it is not, the rod moves and the sensor counts. With a *frozen* position sensor the
reading stands still whatever the rod does, so the push stays on: 2.2-2.7 mA at 1-3 counts short,
above the nominal rod's breakaway (1.95 / 2.13 mA) and far above the cold oil's (0.81 / 0.87 mA), and
the true rod creeps unseen (5.5 mm/s on the nominal plant, lockstep: 11 mm in 2 s) towards the end stop. The
supervision's frozen-sensor check cannot see it: it counts flow only beyond ``motion_current_mA``
(5.5 mA), below which a rod held by static friction on the stickiest certified machine passes the
valve's flow to leakage instead (``daemon/runtime/safety.py``). Below 5.5 mA nothing but the sensor
tells a stuck rod from a sliding one, so the sensor must be made to tell.

What it does. A probe of the sensor, made from the valve:

- While the reference is at rest, the error within the breakaway ramp's engage distance (the ramp
  beyond it has its own give-up, ``stick_recovery``), and the current above ``probe_A``, it times how
  long the reading has not changed (bit for bit: a frozen sensor repeats its value exactly; a live
  one changes by at least a count when the rod moves one).
- After ``verify_s`` with no change, it *probes*: the current is held at ``probe_A`` (0 mA, the
  valve's null, where the commissioned axis holds; any current moves the cold oil's LuGre rod: 0.03
  mm/s at 0.25 mA, 0.65 mm/s at 0.5 mA) until the reading changes. A rod stuck by static friction
  springs back on its pre-sliding elasticity (the seals' and guideways' bristles, 1-2 counts on the
  new seals): the reading changes, and that answer proves the sensor alive and the rod stuck at the
  least current it held over the still time (``proven_A``). The law then acts again, unclamped.
- Probed again: a current above the proven level after ``verify_s`` with the reading unchanged (it
  has not been seen to leave the rod stuck), one at or below it after ``reverify_s`` (1 s), so a
  sensor that freezes later, while the push holds a stuck rod, is found too.
- No answer: the probe holds. Either the sensor is frozen (the rod cannot move at the null: the creep
  is stopped after ``verify_s``, 0.2 mm on the nominal plant, 0.5 mm on cold oil) or a live sensor on
  a rod that did not spring back a count (it stays where it is, inside the tolerance). The next move
  finds out which: a frozen sensor trips the motion checks at once.
- Beyond ``release_m`` (the in-position tolerance) no probe is made or held: the error is real.
  With the breakaway ramp off there is no ramp give-up beyond 3 counts, so ``engage_m`` and
  ``release_m`` are infinite (``daemon.control.axis.rest_guard``): every error at rest is covered.
  A new target, enable, reset or law change (``reset``) forgets everything.

The cost: on a sticky machine one twitch of 1-2 counts after the rod stops short, and one a second
while the push holds it; on the nominal machine now and then a current step when a probe lets the
rod spring back past the rest push's re-arm distance (3 of 1560 judged holds over 1 mA in a
ten-minute real-time AFC run, none in the PD's). Outside the linear certificate: it acts only at
rest, short of the target, on a current that is not the small-signal loop's.

Per tick: a few float compares; no allocation (plain float state, slots).
"""

from __future__ import annotations

from dataclasses import dataclass

_INF = float("inf")
_EPS_S = 1e-9  # a sum of sample periods in float falls short of a whole time by ~1e-18 s per sample


@dataclass(slots=True)
class RestGuard:
    verify_s: float = 0.0  # 0: off
    reverify_s: float = 1.0  # the still time before a probe at or below the proven level
    probe_A: float = 0.0  # the current a probe holds: the valve's null, where the commissioned axis holds
    engage_m: float = 7.5e-5  # the still time counts only within this error (the ramp's own beyond)
    release_m: float = 1.0e-4  # beyond this error no probe is made or held
    # state
    ref_x_m: float = _INF  # the reading the still time is measured from
    still_s: float = 0.0
    held_A: float = _INF  # the least |i| held over the still time
    probe_held_A: float = _INF  # held_A when the running probe began
    probing: bool = False
    proven_A: float = -1.0  # < 0: nothing proven in this stop
    clamped: bool = False  # this tick's current was clamped (telemetry, the caller's ramp reset)

    def reset(self) -> None:
        self.ref_x_m = _INF
        self.still_s = 0.0
        self.held_A = self.probe_held_A = _INF
        self.probing = False
        self.proven_A = -1.0
        self.clamped = False

    def apply(self, i_A: float, error_m: float, x_m: float, ref_at_rest: bool, dt_s: float) -> float:
        """The current ``i_A`` (law and ramp) with the guard's clamp; ``x_m`` the measured reading."""
        self.clamped = False
        if self.verify_s <= 0.0:
            return i_A
        e = error_m if error_m >= 0.0 else -error_m
        if not ref_at_rest or e > self.release_m:
            self.probing = False
            self.still_s = 0.0
            self.ref_x_m = x_m
            self.held_A = _INF
            return i_A
        if x_m != self.ref_x_m:  # the reading changed: the sensor is alive
            self.ref_x_m = x_m
            self.still_s = 0.0
            self.held_A = _INF
            if self.probing:  # the probe's answer: the rod held still at probe_held_A, seen by a live sensor
                self.probing = False
                self.proven_A = self.probe_held_A
        if self.probing:
            self.clamped = True
            return self.probe_A if i_A > 0.0 else -self.probe_A
        a = i_A if i_A >= 0.0 else -i_A
        if a > self.probe_A and e <= self.engage_m:
            self.still_s += dt_s
            if a < self.held_A:
                self.held_A = a
            # A current the rod has not been seen to stick at: verify_s. At or below the proven level:
            # reverify_s, so a sensor that froze later is found too.
            if self.still_s >= (self.verify_s if a > self.proven_A else self.reverify_s) - _EPS_S:
                self.probing = True
                self.probe_held_A = self.held_A
                self.still_s = 0.0
                self.clamped = True
                return self.probe_A if i_A > 0.0 else -self.probe_A
        else:
            self.still_s = 0.0
            self.held_A = _INF
        return i_A
