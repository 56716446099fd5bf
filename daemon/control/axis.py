"""One axis's control step: sensor sample in, valve current out (paper Fig. 14).

``AxisControl.step`` is what the 1 kHz loop calls for every axis, every tick. It allocates
nothing: the observer, trajectory and controller are preallocated and updated in place, and every
internal signal stays readable as an attribute for telemetry.
"""

from __future__ import annotations

import math

from daemon.config import AxisConfig
from daemon.control.controllers import ControlGains, ControllerKind, TrackingController
from daemon.control.gains import control_gains, observer_params
from daemon.control.observer import CombinedObserver
from daemon.control.rest_guard import RestGuard
from daemon.control.stick_recovery import StickRecovery
from daemon.control.trajectory import MoveLimits, Trajectory, plan_move, plan_stop
from hal import SensorSample


def stick_recovery(cfg: AxisConfig, cap_A: float) -> StickRecovery:
    """The breakaway ramp the config asks for (``[controller]`` ``breakaway_*``; off at rate 0)."""
    c = cfg.controller
    return StickRecovery(c.breakaway_ramp_mA_per_s * 1e-3, c.breakaway_max_mA * 1e-3, c.breakaway_engage_m,
                         c.breakaway_still_m_per_s, c.breakaway_bleed_s, cap_A, c.breakaway_give_up_s)


def rest_guard(cfg: AxisConfig, in_position_tolerance_m: float, stick: StickRecovery) -> RestGuard:
    """The at-rest probe the config asks for (``[controller]`` ``rest_verify_s``; off at 0). It covers
    what the breakaway ramp ``stick`` does not: the errors within its engage distance, or, with the
    ramp off, every error at rest (no ramp, no ramp give-up: a frozen sensor 4-16 counts short left
    i_th + K1 e, 2.9-5.4 mA, driving the rod unseen)."""
    c = cfg.controller
    ramp_on = stick.rate_A_per_s > 0.0
    return RestGuard(c.rest_verify_s, c.rest_reverify_s, c.rest_probe_current_mA * 1e-3,
                     stick.engage_m if ramp_on else math.inf, in_position_tolerance_m if ramp_on else math.inf)


class AxisControl:
    __slots__ = ("name", "cfg", "head_area_m2", "rod_area_m2", "limits", "observer", "trajectory",
                 "controller", "gains", "t_s", "position_m", "error_m", "current_A", "force_N", "started",
                 "open_loop", "stick", "guard")

    def __init__(self, name: str, cfg: AxisConfig, sample_period_s: float,
                 kind: ControllerKind | None = None, *, in_position_tolerance_m: float) -> None:
        """``in_position_tolerance_m``: the config's ``targets.in_position_tolerance_m`` (where the rest
        guard stops probing: ``rest_guard``)."""
        self.name = name
        self.cfg = cfg
        self.head_area_m2 = cfg.mechanics.head_area_m2
        self.rod_area_m2 = cfg.mechanics.rod_area_m2
        self.limits = MoveLimits(cfg.limits.velocity_m_per_s, cfg.limits.accel_m_per_s2,
                                 cfg.limits.soft_min_m, cfg.limits.soft_max_m)
        self.observer = CombinedObserver(observer_params(cfg, sample_period_s))
        self.trajectory = Trajectory.hold(0.0, 0.0)
        kind = kind or cfg.controller.kind
        self.gains = {k: control_gains(cfg, k, sample_period_s) for k in ControllerKind}
        self.controller = TrackingController(self.gains[kind])
        self.stick = stick_recovery(cfg, self.gains[kind].rest_current_cap_A)
        self.guard = rest_guard(cfg, in_position_tolerance_m, self.stick)
        self.t_s = 0.0
        self.position_m = 0.0
        self.error_m = 0.0
        self.current_A = 0.0
        self.force_N = 0.0
        self.started = False
        #: A preset current reference (``current_at(t_s)``) that replaces the controller (the quasi-static
        #: test's open loop), or None. Set and cleared by the loop's OPEN_LOOP command.
        self.open_loop = None

    def _reset_rest(self) -> None:
        """What acts only at rest (the breakaway ramp, the rest guard's probe) starts again from nothing."""
        self.stick.reset()
        self.guard.reset()

    # -- commands (off the per-tick path, or once per accepted target) ------------------------------
    @property
    def kind(self) -> ControllerKind:
        return self.controller.gains.kind

    def select(self, kind: ControllerKind) -> None:
        """Switch control law. Bumpless enough: neither law has an integrator to wind up (the breakaway
        ramp, bounded and active only at rest, starts again from nothing)."""
        self.controller.gains = self.gains[kind]
        self._reset_rest()

    def set_gains(self, gains: ControlGains) -> None:
        """Run explicit gains (gain search, commissioning)."""
        self.gains[gains.kind] = gains
        self.controller.gains = gains
        self._reset_rest()

    def start(self, sample: SensorSample, t_s: float) -> None:
        """Initialise the observer on a valid sample and hold where the axis is."""
        self.observer.reset(sample.position_m, sample.t_s, sample.seq)
        self.trajectory = Trajectory.hold(t_s, sample.position_m)
        self.trajectory.evaluate(t_s)
        self.position_m = sample.position_m
        self.t_s = t_s
        self._reset_rest()
        self.started = True

    def plan(self, target_m: float, t_s: float, duration_s: float | None = None,
             limits: MoveLimits | None = None) -> Trajectory:
        """Plan (do not start) a move from the desired state at ``t_s`` (raises TrajectoryError).

        Planning costs milliseconds, so the daemon plans off the tick and hands the result over;
        this reads the running trajectory without writing to it, so it is safe on another thread.
        ``limits`` overrides the axis's planning limits for this move (a slower move on request).
        """
        current = self.trajectory
        p0, v0, a0 = current.state_at(t_s)
        return plan_move(t_s, p0, v0, a0, target_m, limits or self.limits, duration_s, current=current)

    def follow(self, trajectory: Trajectory) -> None:
        """Switch the reference (a single reference swap: the tick sees the old or the new one)."""
        self.trajectory = trajectory
        self._reset_rest()  # every new target starts without a breakaway ramp

    def move_to(self, target_m: float, t_s: float, duration_s: float | None = None) -> Trajectory:
        """Plan and start; a rejected target raises and leaves the running move untouched."""
        new = self.plan(target_m, t_s, duration_s)
        self.trajectory = new
        self._reset_rest()
        return new

    def hold(self, t_s: float) -> None:
        """Stop following the move: bring the reference to rest smoothly, wherever that ends.

        The stop is the planner's (``plan_stop``); if no stop fits the limits, the running move is
        finished instead (it is admissible and ends at rest).
        """
        stop = self.plan_hold(t_s)
        if stop is not None:
            self.trajectory = stop

    def plan_hold(self, t_s: float) -> Trajectory | None:
        """``hold``'s plan without starting it (thread-safe like ``plan``); None when at rest."""
        traj = self.trajectory
        p, v, a = traj.state_at(t_s)
        if v == 0.0 and a == 0.0 and t_s >= traj.t_end_s:
            return None
        stop = plan_stop(t_s, p, v, a, self.limits)
        return Trajectory(stop if stop is not None else traj.active_segment(t_s))

    @property
    def moving(self) -> bool:
        return self.t_s < self.trajectory.t_end_s

    # -- the per-tick step ----------------------------------------------------------------------
    def step(self, sample: SensorSample, t_s: float) -> float:
        """One control period. ``t_s`` is the tick time on the loop's clock."""
        self.t_s = t_s
        self.position_m = x = sample.position_m
        # Actuator force from the two chamber pressures (eq. 1: F_a = p_h*A_h - p_r*A_r).
        self.force_N = f_a = sample.p_head_Pa * self.head_area_m2 - sample.p_rod_Pa * self.rod_area_m2
        obs = self.observer
        obs.update(x, f_a, sample.t_s, sample.seq)
        src = self.open_loop
        if src is not None:
            # Open loop: no reference to follow (so no following error); the current is limited like
            # the controller's output.
            i = src.current_at(t_s)
            lim = self.controller.gains.current_limit_A
            self.error_m = 0.0
            self._reset_rest()
            self.current_A = lim if i > lim else -lim if i < -lim else i
            return self.current_A
        traj = self.trajectory
        traj.evaluate(t_s)
        self.error_m = traj.position_m - x
        stale = obs.stale_ticks
        if stale:
            # No new sample this tick (the observer holds its estimates): the reference has moved on
            # a period, the last position has not. Predict it over its age at the held v_hat, so a
            # late sample is not read as a following error of v*dt (0.19 mm, 1.5 mA of K1 e at
            # 0.19 m/s). Bounded by the gap the observer bridges; the supervision sees the measured x.
            age_s = stale * obs.p.sample_period_s
            if age_s > obs.p.max_dt_s:
                age_s = obs.p.max_dt_s
            x += obs.velocity_m_per_s * age_s
        i = self.controller.compute(traj.position_m, traj.velocity_m_per_s, traj.accel_m_per_s2,
                                    x, obs.velocity_m_per_s, obs.accel_m_per_s2, obs.coulomb_param_N)
        # A rod stuck short of the target by static friction: the breakaway ramp (stick_recovery).
        at_rest = t_s >= traj.t_end_s
        dt = obs.p.sample_period_s
        i = self.stick.apply(i, self.error_m, at_rest, obs.velocity_m_per_s, dt)
        # No current that could move the rod held at rest unless the sensor shows it alive (rest_guard).
        self.current_A = self.guard.apply(i, self.error_m, sample.position_m, at_rest, dt)
        if self.guard.clamped:
            self.stick.reset()  # the ramp does not climb (or count towards its give-up) under the clamp
        return self.current_A
