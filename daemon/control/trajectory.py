"""Quintic trajectories (paper section VI-D, after Andersson [24]).

A quintic polynomial is the lowest order that meets position, velocity and acceleration at both
ends, so jerk stays finite and the valve is not kicked. Rest-to-rest moves of distance D in time T
peak at 1.875*D/T velocity and 5.774*D/T^2 acceleration (at t = T/2 and t = T*(1/2 -/+ sqrt(3)/6)),
which fixes T from the axis's limits. A new target during a move replans from the current *desired*
state (never the measured one, so the reference stays continuous) to the new target at rest.

``QuinticSegment.evaluate`` is called every tick: plain floats, no allocation.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np

#: Peak |v| of a rest-to-rest quintic is PEAK_VELOCITY_FACTOR * D / T.
PEAK_VELOCITY_FACTOR = 1.875
#: Peak |a| of a rest-to-rest quintic is PEAK_ACCEL_FACTOR * D / T^2 (10*sqrt(3)/3).
PEAK_ACCEL_FACTOR = 10.0 * math.sqrt(3.0) / 3.0


class TrajectoryError(ValueError):
    """A requested move cannot be planned inside the limits."""


MAX_PLANNED_DURATION_S = 1.0e5  # far beyond any targets.max_move_time_s (at most 3600 s); T**5 stays finite


def rest_to_rest_duration_s(distance_m: float, v_max_m_per_s: float, a_max_m_per_s2: float,
                            min_duration_s: float = 0.0) -> float:
    """Shortest T for which a rest-to-rest quintic over ``distance_m`` respects both limits."""
    if v_max_m_per_s <= 0.0 or a_max_m_per_s2 <= 0.0:
        raise TrajectoryError("velocity and acceleration limits must be positive")
    d = abs(distance_m)
    t_v = PEAK_VELOCITY_FACTOR * d / v_max_m_per_s
    t_a = math.sqrt(PEAK_ACCEL_FACTOR * d / a_max_m_per_s2)
    T = max(t_v, t_a, min_duration_s)
    # A refusal, not an OverflowError out of T**5 (whoever called with limits that small).
    if not T <= MAX_PLANNED_DURATION_S:
        raise TrajectoryError(f"the move would take {T:.3g} s: the limits are too small for {d:.6g} m")
    return T


@dataclass(slots=True)
class QuinticSegment:
    """p(t) = sum c_k (t - t0)^k, k = 0..5, on [t0, t0 + T]; held at the end state afterwards."""

    t0_s: float = 0.0
    duration_s: float = 0.0
    c0: float = 0.0
    c1: float = 0.0
    c2: float = 0.0
    c3: float = 0.0
    c4: float = 0.0
    c5: float = 0.0
    end_position_m: float = 0.0
    end_velocity_m_per_s: float = 0.0
    end_accel_m_per_s2: float = 0.0
    # Outputs of the last evaluate(), read by the controller and telemetry.
    position_m: float = 0.0
    velocity_m_per_s: float = 0.0
    accel_m_per_s2: float = 0.0

    @classmethod
    def plan(cls, t0_s: float, duration_s: float,
             p0: float, v0: float, a0: float, p1: float, v1: float = 0.0, a1: float = 0.0) -> QuinticSegment:
        """General boundary conditions (position, velocity, acceleration at both ends)."""
        seg = cls()
        seg.set(t0_s, duration_s, p0, v0, a0, p1, v1, a1)
        return seg

    def set(self, t0_s: float, duration_s: float,
            p0: float, v0: float, a0: float, p1: float, v1: float = 0.0, a1: float = 0.0) -> None:
        if not duration_s > 0.0:
            # A zero-length segment is a hold at p1 (used for "stay where you are").
            self.t0_s, self.duration_s = t0_s, 0.0
            self.c0, self.c1, self.c2, self.c3, self.c4, self.c5 = p1, 0.0, 0.0, 0.0, 0.0, 0.0
        else:
            T = duration_s
            T2, T3, T4, T5 = T * T, T ** 3, T ** 4, T ** 5
            h = p1 - p0
            # Closed-form solution of the 6x6 boundary-value system.
            self.c0, self.c1, self.c2 = p0, v0, 0.5 * a0
            self.c3 = (20.0 * h - (8.0 * v1 + 12.0 * v0) * T - (3.0 * a0 - a1) * T2) / (2.0 * T3)
            self.c4 = (-30.0 * h + (14.0 * v1 + 16.0 * v0) * T + (3.0 * a0 - 2.0 * a1) * T2) / (2.0 * T4)
            self.c5 = (12.0 * h - 6.0 * (v1 + v0) * T - (a0 - a1) * T2) / (2.0 * T5)
            self.t0_s, self.duration_s = t0_s, T
        self.end_position_m, self.end_velocity_m_per_s, self.end_accel_m_per_s2 = p1, v1, a1

    @property
    def t_end_s(self) -> float:
        return self.t0_s + self.duration_s

    def evaluate(self, t_s: float) -> None:
        """Set position/velocity/acceleration at ``t_s`` (clamped to the segment; extrapolates the end
        state linearly when v1 != 0)."""
        tau = t_s - self.t0_s
        if tau <= 0.0:
            tau = 0.0
        elif tau >= self.duration_s:
            over = tau - self.duration_s
            self.position_m = self.end_position_m + self.end_velocity_m_per_s * over
            self.velocity_m_per_s = self.end_velocity_m_per_s
            self.accel_m_per_s2 = self.end_accel_m_per_s2 if self.end_velocity_m_per_s else 0.0
            return
        c1, c2, c3, c4, c5 = self.c1, self.c2, self.c3, self.c4, self.c5
        self.position_m = self.c0 + tau * (c1 + tau * (c2 + tau * (c3 + tau * (c4 + tau * c5))))
        self.velocity_m_per_s = c1 + tau * (2.0 * c2 + tau * (3.0 * c3 + tau * (4.0 * c4 + tau * 5.0 * c5)))
        self.accel_m_per_s2 = 2.0 * c2 + tau * (6.0 * c3 + tau * (12.0 * c4 + tau * 20.0 * c5))

    def extrema(self, samples: int = 200) -> tuple[float, float, float, float]:
        """(min position, max position, max |v|, max |a|) over the segment.

        Dense sampling, then the position extrema are refined by golden-section search between the
        neighbours of the best samples, so a soft-limit check is exact to well under a micrometre
        (sampling alone misses an overshoot of ~a*(T/2n)^2/2, micrometres on a long move).
        Used only when planning (off the per-tick path).
        """
        if self.duration_s <= 0.0:
            return self.c0, self.c0, 0.0, 0.0
        saved = (self.position_m, self.velocity_m_per_s, self.accel_m_per_s2)
        h = self.duration_s / samples
        pmin = pmax = self.c0
        kmin = kmax = 0
        vmax = amax = 0.0
        for k in range(samples + 1):
            self.evaluate(self.t0_s + h * k)
            p = self.position_m
            if p < pmin:
                pmin, kmin = p, k
            if p > pmax:
                pmax, kmax = p, k
            vmax = max(vmax, abs(self.velocity_m_per_s))
            amax = max(amax, abs(self.accel_m_per_s2))
        pmin = min(pmin, self._refine(kmin, h, samples, -1.0))
        pmax = max(pmax, self._refine(kmax, h, samples, 1.0))
        self.position_m, self.velocity_m_per_s, self.accel_m_per_s2 = saved
        return pmin, pmax, vmax, amax

    def _refine(self, k: int, h: float, samples: int, sign: float) -> float:
        """Golden-section search for the extremum of sign*p(t) in [t_(k-1), t_(k+1)]."""
        lo = self.t0_s + h * max(k - 1, 0)
        hi = self.t0_s + h * min(k + 1, samples)
        g = 0.6180339887498949
        best = -math.inf
        for _ in range(40):
            a = hi - g * (hi - lo)
            b = lo + g * (hi - lo)
            self.evaluate(a)
            fa = sign * self.position_m
            self.evaluate(b)
            fb = sign * self.position_m
            best = max(best, fa, fb)
            if fa > fb:
                hi = b
            else:
                lo = a
        return sign * best


@dataclass(slots=True)
class MoveLimits:
    velocity_m_per_s: float
    accel_m_per_s2: float
    min_position_m: float
    max_position_m: float
    min_duration_s: float = 0.0


class Trajectory:
    """The reference the loop follows: one quintic, or a stop quintic then a rest-to-rest quintic.

    Same read interface as ``QuinticSegment`` (``evaluate`` then ``position_m`` ...), so the tick
    does not care which. ``evaluate`` allocates nothing.
    """

    __slots__ = ("first", "second", "position_m", "velocity_m_per_s", "accel_m_per_s2")

    def __init__(self, first: QuinticSegment, second: QuinticSegment | None = None) -> None:
        self.first = first
        self.second = second
        self.position_m = first.c0
        self.velocity_m_per_s = 0.0
        self.accel_m_per_s2 = 0.0

    @classmethod
    def hold(cls, t_s: float, position_m: float) -> Trajectory:
        return cls(QuinticSegment.plan(t_s, 0.0, position_m, 0.0, 0.0, position_m))

    @property
    def t_end_s(self) -> float:
        return (self.second or self.first).t_end_s

    @property
    def target_m(self) -> float:
        return (self.second or self.first).end_position_m

    def active_segment(self, t_s: float) -> QuinticSegment:
        return self.first if (self.second is None or t_s < self.first.t_end_s) else self.second

    def state_at(self, t_s: float) -> tuple[float, float, float]:
        """(position, velocity, acceleration) at ``t_s`` without touching this object's outputs.

        For planners on other threads: ``evaluate`` writes the attributes the tick reads, so a
        second thread must never call it on the trajectory the tick is following.
        """
        probe = copy.copy(self.active_segment(t_s))
        probe.evaluate(t_s)
        return probe.position_m, probe.velocity_m_per_s, probe.accel_m_per_s2

    def evaluate(self, t_s: float) -> None:
        seg = self.active_segment(t_s)
        seg.evaluate(t_s)
        self.position_m = seg.position_m
        self.velocity_m_per_s = seg.velocity_m_per_s
        self.accel_m_per_s2 = seg.accel_m_per_s2


def _replan_peaks(v0: float, a0: float, limits: MoveLimits) -> tuple[float, float]:
    """A replanned move may not exceed the limits further than the state it starts from already does."""
    return (max(limits.velocity_m_per_s, abs(v0)) * (1 + 1e-6), max(limits.accel_m_per_s2, abs(a0)) * (1 + 1e-6))


def _dense_peaks(seg: QuinticSegment, samples: int) -> tuple[float, float, float, float]:
    """``extrema`` without the refinement, vectorised: (min p, max p, max |v|, max |a|) on the grid."""
    c = (seg.c0, seg.c1, seg.c2, seg.c3, seg.c4, seg.c5)
    tau = np.linspace(0.0, seg.duration_s, samples + 1)
    p = np.polyval(c[::-1], tau)
    v = np.polyval([5 * c[5], 4 * c[4], 3 * c[3], 2 * c[2], c[1]], tau)
    a = np.polyval([20 * c[5], 12 * c[4], 6 * c[3], 2 * c[2]], tau)
    return float(p.min()), float(p.max()), float(np.abs(v).max()), float(np.abs(a).max())


_SCREEN_SAMPLES = 20
_SCREEN_GRID = np.arange(_SCREEN_SAMPLES + 1) / _SCREEN_SAMPLES  # built once: fewer numpy calls per plan


def _may_fit(durations: list[float], p0: float, v0: float, a0: float, p1: float,
             v_lim: float, a_lim: float) -> list[float]:
    """The durations, in order, less those whose sampled peak |v| or |a| is over the limit.

    A replan tries up to 60 durations and ``_inside`` costs ~25 us each, over a millisecond in all
    on the thread that shares the loop's process; one array test of all of them costs a fraction.
    Only a screen: each survivor still gets ``_inside``, in order, so the plan is the one the
    one-by-one search finds. It is conservative: its 20 points are a subset of
    ``_inside``'s 100 (20 divides 100), so its peak is never above ``_inside``'s, and a candidate
    is dropped only when that peak exceeds the limit by more than 1e-9 relative, far beyond the
    rounding between the two evaluations. The coefficients are ``QuinticSegment.set``'s with
    v1 = a1 = 0 (paper section VI-A's quintic).
    """
    T = np.asarray(durations)[:, None]
    T2 = T * T
    h = p1 - p0
    c1, c2 = v0, 0.5 * a0
    c3 = (20.0 * h - 12.0 * v0 * T - 3.0 * a0 * T2) / (2.0 * T2 * T)
    c4 = (-30.0 * h + 16.0 * v0 * T + 3.0 * a0 * T2) / (2.0 * T2 * T2)
    c5 = (12.0 * h - 6.0 * v0 * T - a0 * T2) / (2.0 * T2 * T2 * T)
    tau = T * _SCREEN_GRID
    v = (((5.0 * c5 * tau + 4.0 * c4) * tau + 3.0 * c3) * tau + 2.0 * c2) * tau + c1
    a = ((20.0 * c5 * tau + 12.0 * c4) * tau + 6.0 * c3) * tau + 2.0 * c2
    ok = (np.abs(v).max(axis=1) <= v_lim * (1.0 + 1e-9)) & (np.abs(a).max(axis=1) <= a_lim * (1.0 + 1e-9))
    return [d for d, keep in zip(durations, ok.tolist(), strict=True) if keep]


def _inside(seg: QuinticSegment, v_lim: float, a_lim: float, limits: MoveLimits) -> bool:
    """Peaks inside the limits. The vectorised grid decides most candidates at once (a replan tries
    dozens, and the Python ``extrema`` costs ~0.1 ms each); only a candidate whose sampled position
    comes within the grid's blind spot of a soft limit gets the exact, refined ``extrema``."""
    n = 100
    if seg.duration_s <= 0.0:
        return limits.min_position_m - 1e-9 <= seg.c0 <= limits.max_position_m + 1e-9
    pmin, pmax, vmax, amax = _dense_peaks(seg, n)
    if vmax > v_lim or amax > a_lim:
        return False
    # Between grid points p can exceed the sampled extremum by at most a_max*(h/2)^2/2 (h = T/n).
    h = seg.duration_s / n
    blind = max(amax, a_lim) * (0.5 * h) ** 2 + 1e-9  # twice the bound: the sampled a_max runs low too
    if pmin - blind >= limits.min_position_m and pmax + blind <= limits.max_position_m:
        return True
    pmin, pmax, vmax, amax = seg.extrema(n)
    return (vmax <= v_lim and amax <= a_lim
            and pmin >= limits.min_position_m - 1e-9 and pmax <= limits.max_position_m + 1e-9)


def plan_stop(t0_s: float, p0: float, v0: float, a0: float, limits: MoveLimits) -> QuinticSegment | None:
    """The shortest smooth stop from (p0, v0, a0) inside the limits, or None if none exists.

    The stop distance is that of the cubic velocity ramp from (v0, a0) to rest in T,
    v0*T/2 + a0*T^2/12, so the deceleration is monotonic; T grows by 8 % steps from the time a
    limited deceleration needs (1.5*|v0|/a_max) until peaks and positions are inside the limits.
    """
    v_lim, a_lim = _replan_peaks(v0, a0, limits)
    stop = QuinticSegment()
    T = max(1.5 * abs(v0) / limits.accel_m_per_s2, 0.01)
    for _ in range(40):
        stop.set(t0_s, T, p0, v0, a0, p0 + 0.5 * v0 * T + a0 * T * T / 12.0)
        if _inside(stop, v_lim, a_lim, limits):
            return stop
        T *= 1.08
    return None


def plan_move(t0_s: float, p0: float, v0: float, a0: float, target_m: float, limits: MoveLimits,
              duration_s: float | None = None, current: Trajectory | None = None) -> Trajectory:
    """Plan from (p0, v0, a0) at ``t0_s`` to ``target_m`` at rest, inside ``limits``.

    From rest the shortest admissible duration is exact (``rest_to_rest_duration_s``). From a moving
    state (replanning) no closed form exists, and admissibility is not monotonic in T (a longer move
    from a fast state overshoots further), so durations on a geometric grid from well below the
    rest-to-rest time upward are tried and the shortest admissible one is taken. When no single
    quintic fits (a target behind a fast move, near a limit), the axis is first brought to rest
    with a smooth stop quintic (distance v0*T/2 + a0*T^2/12, the cubic velocity ramp to rest) and then
    moved rest-to-rest. Failing that (a fast move ending right at a soft limit), the running move
    ``current``, which is admissible and ends at rest, is finished first. ``duration_s`` asks for a
    longer move than the limits need (never a shorter one). Costs up to a few milliseconds: plan off the per-tick path.
    Raises ``TrajectoryError``.
    """
    if not (limits.min_position_m <= target_m <= limits.max_position_m):
        raise TrajectoryError(
            f"target {target_m:.6f} m outside [{limits.min_position_m:.6f}, {limits.max_position_m:.6f}] m")
    t_rr = rest_to_rest_duration_s(target_m - p0, limits.velocity_m_per_s, limits.accel_m_per_s2,
                                   limits.min_duration_s)
    if v0 == 0.0 and a0 == 0.0:
        return Trajectory(QuinticSegment.plan(t0_s, max(t_rr, duration_s or 0.0), p0, 0.0, 0.0, target_m))
    v_lim, a_lim = _replan_peaks(v0, a0, limits)
    seg = QuinticSegment()
    T = max(0.25 * t_rr, limits.min_duration_s, duration_s or 0.0, 0.01)
    durations = []
    for _ in range(60):
        durations.append(T)
        T *= 1.08
    for T in _may_fit(durations, p0, v0, a0, target_m, v_lim, a_lim):
        seg.set(t0_s, T, p0, v0, a0, target_m)
        if _inside(seg, v_lim, a_lim, limits):
            return Trajectory(seg)
    # Stop first, then go.
    stop = plan_stop(t0_s, p0, v0, a0, limits)
    if stop is not None:
        p_stop = stop.end_position_m
        t_go = rest_to_rest_duration_s(target_m - p_stop, limits.velocity_m_per_s, limits.accel_m_per_s2,
                                       limits.min_duration_s)
        if duration_s is not None:
            t_go = max(t_go, duration_s - stop.duration_s)
        return Trajectory(stop, QuinticSegment.plan(stop.t_end_s, t_go, p_stop, 0.0, 0.0, target_m))
    if current is not None:
        active = current.active_segment(t0_s)
        p_end = active.end_position_m
        t_go = rest_to_rest_duration_s(target_m - p_end, limits.velocity_m_per_s, limits.accel_m_per_s2,
                                       limits.min_duration_s)
        return Trajectory(active, QuinticSegment.plan(active.t_end_s, t_go, p_end, 0.0, 0.0, target_m))
    raise TrajectoryError("cannot bring the axis to rest inside the soft limits from its current desired state")
