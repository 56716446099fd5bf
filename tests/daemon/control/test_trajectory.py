"""Quintic trajectory: boundary conditions, peak factors, limits, replanning (hypothesis properties)."""

import math

import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st

from daemon.control.trajectory import (
    PEAK_ACCEL_FACTOR,
    PEAK_VELOCITY_FACTOR,
    MoveLimits,
    QuinticSegment,
    TrajectoryError,
    plan_move,
    rest_to_rest_duration_s,
)

pos = st.floats(-0.5, 0.5, allow_nan=False)
vel = st.floats(-1.0, 1.0, allow_nan=False)
acc = st.floats(-20.0, 20.0, allow_nan=False)
dur = st.floats(0.05, 2.0, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(p0=pos, v0=vel, a0=acc, p1=pos, v1=vel, a1=acc, T=dur, t0=st.floats(0, 100))
def test_general_boundary_conditions_are_met(p0, v0, a0, p1, v1, a1, T, t0):
    seg = QuinticSegment.plan(t0, T, p0, v0, a0, p1, v1, a1)
    seg.evaluate(t0)
    assert seg.position_m == pytest.approx(p0, abs=1e-9)
    assert seg.velocity_m_per_s == pytest.approx(v0, abs=1e-9)
    assert seg.accel_m_per_s2 == pytest.approx(a0, abs=1e-9)
    # Evaluate just inside the end so the polynomial (not the hold branch) is checked.
    seg.evaluate(t0 + T * (1 - 1e-12))
    assert seg.position_m == pytest.approx(p1, abs=1e-6)
    assert seg.velocity_m_per_s == pytest.approx(v1, abs=1e-5)
    assert seg.accel_m_per_s2 == pytest.approx(a1, abs=1e-3)


def test_worked_rest_to_rest_values():
    # D = 0.05 m in T = 0.5 s: p(T/2) = 0.025 m, v(T/2) = 1.875*D/T, a(T/2) = 0.
    seg = QuinticSegment.plan(0.0, 0.5, 0.0, 0.0, 0.0, 0.05)
    seg.evaluate(0.25)
    assert seg.position_m == pytest.approx(0.025, abs=1e-12)
    assert seg.velocity_m_per_s == pytest.approx(0.1875, rel=1e-12)
    assert seg.accel_m_per_s2 == pytest.approx(0.0, abs=1e-12)
    # Peak acceleration at t = T*(1/2 - sqrt(3)/6): 5.774*D/T^2.
    seg.evaluate(0.5 * (0.5 - math.sqrt(3) / 6))
    assert seg.accel_m_per_s2 == pytest.approx(PEAK_ACCEL_FACTOR * 0.05 / 0.25, rel=1e-9)
    assert PEAK_ACCEL_FACTOR == pytest.approx(5.774, abs=1e-3)
    # Held at the end afterwards.
    seg.evaluate(10.0)
    assert (seg.position_m, seg.velocity_m_per_s, seg.accel_m_per_s2) == (0.05, 0.0, 0.0)


@settings(max_examples=200, deadline=None)
@given(d=st.floats(1e-4, 0.3), vmax=st.floats(0.05, 1.0), amax=st.floats(0.5, 50.0))
def test_rest_to_rest_duration_respects_limits_and_is_tight(d, vmax, amax):
    T = rest_to_rest_duration_s(d, vmax, amax)
    seg = QuinticSegment.plan(0.0, T, 0.0, 0.0, 0.0, d)
    _, _, vpk, apk = seg.extrema(2000)
    assert vpk <= vmax * (1 + 1e-6)
    assert apk <= amax * (1 + 1e-6)
    # Tight: one of the two limits is reached (to sampling accuracy).
    assert max(vpk / vmax, apk / amax) > 0.999
    assert vpk == pytest.approx(PEAK_VELOCITY_FACTOR * d / T, rel=1e-4)


@settings(max_examples=150, deadline=None)
@given(p0=st.floats(0.02, 0.28), first=st.floats(0.01, 0.29), frac=st.floats(0.0, 1.0), target=st.floats(0.01, 0.29))
@example(p0=0.03125, first=0.01, frac=0.78125, target=0.25)  # once overshot the soft limit by 1.2 um
def test_replanning_mid_move_is_continuous_and_inside_limits(p0, first, frac, target):
    """A new target arrives at any instant of a running move (the states real replanning sees)."""
    lim = MoveLimits(0.4, 6.0, 0.01, 0.29)
    move = plan_move(0.0, p0, 0.0, 0.0, first, lim)
    t = frac * move.t_end_s
    move.evaluate(t)
    x, v, a = move.position_m, move.velocity_m_per_s, move.accel_m_per_s2
    traj = plan_move(t, x, v, a, target, lim, current=move)
    prev = None
    for k in range(2001):
        tk = t + (traj.t_end_s - t) * k / 2000
        traj.evaluate(tk)
        state = (traj.position_m, traj.velocity_m_per_s, traj.accel_m_per_s2)
        if k == 0:
            assert state == pytest.approx((x, v, a), abs=1e-9)
        assert 0.01 - 1e-6 <= state[0] <= 0.29 + 1e-6
        assert abs(state[1]) <= 0.4 * 1.01
        assert abs(state[2]) <= 6.0 * 1.01
        if prev is not None:  # continuous position and velocity, also across a stop-then-go junction
            dt = (traj.t_end_s - t) / 2000
            assert abs(state[0] - prev[0]) <= 0.41 * dt + 1e-9
            assert abs(state[1] - prev[1]) <= 6.1 * dt + 1e-9
        prev = state
    traj.evaluate(traj.t_end_s + 1.0)
    assert traj.position_m == pytest.approx(target) and traj.velocity_m_per_s == 0.0


def test_replanning_that_cannot_stop_inside_the_limits_is_refused():
    # Fast towards the upper soft limit, 5 mm from it: no admissible stop exists, and the planner
    # says so instead of overshooting.
    with pytest.raises(TrajectoryError):
        plan_move(0.0, 0.285, 0.4, 0.0, 0.125, MoveLimits(0.4, 6.0, 0.01, 0.29))


def test_target_outside_limits_is_rejected():
    with pytest.raises(TrajectoryError, match="outside"):
        plan_move(0.0, 0.1, 0.0, 0.0, 0.5, MoveLimits(0.4, 6.0, 0.01, 0.29))


def test_requested_duration_only_lengthens():
    lim = MoveLimits(0.4, 6.0, 0.0, 1.0)
    fast = plan_move(0.0, 0.1, 0, 0, 0.2, lim)
    slow = plan_move(0.0, 0.1, 0, 0, 0.2, lim, duration_s=2.0)
    short = plan_move(0.0, 0.1, 0, 0, 0.2, lim, duration_s=0.01)
    assert slow.t_end_s == 2.0
    assert short.t_end_s == fast.t_end_s


@settings(max_examples=60, deadline=None)
@given(p0=st.floats(0.02, 0.28), first=st.floats(0.01, 0.29), frac=st.floats(0.0, 1.0))
def test_hold_brings_a_running_move_to_rest_smoothly_inside_the_limits(p0, first, frac):
    """AxisControl.hold (the controlled stop): continuous from the desired state, at rest after, inside the limits."""
    from daemon.config import DaemonConfig
    from daemon.control.axis import AxisControl
    from hal import SensorSample

    cfg = DaemonConfig()
    ax = AxisControl("x", cfg.axes["x"], 1e-3, in_position_tolerance_m=cfg.targets.in_position_tolerance_m)
    lim = ax.limits
    ax.start(SensorSample("x", seq=0, t_s=0.0, position_m=p0), 0.0)
    move = ax.move_to(first, 0.0)
    t = frac * move.t_end_s
    move.evaluate(t)
    before = (move.position_m, move.velocity_m_per_s, move.accel_m_per_s2)
    ax.hold(t)
    traj = ax.trajectory
    traj.evaluate(t)
    assert (traj.position_m, traj.velocity_m_per_s, traj.accel_m_per_s2) == pytest.approx(before, abs=1e-9)
    n = 500
    for k in range(n + 1):
        traj.evaluate(t + (traj.t_end_s - t) * k / n)
        assert lim.min_position_m - 1e-9 <= traj.position_m <= lim.max_position_m + 1e-9
        assert abs(traj.velocity_m_per_s) <= lim.velocity_m_per_s * 1.01
        assert abs(traj.accel_m_per_s2) <= lim.accel_m_per_s2 * 1.01
    traj.evaluate(traj.t_end_s + 1.0)
    assert traj.velocity_m_per_s == 0.0 and traj.accel_m_per_s2 == 0.0


@pytest.mark.parametrize("vmax, amax", [(1e-300, 3.0), (0.2, 1e-300), (5e-324, 5e-324)])
def test_limits_too_small_to_plan_with_are_refused_not_an_overflow(vmax, amax):
    """A planning limit of 1e-300 m/s (the config's hypothesis test found it) made T**5 overflow:
    an OverflowError out of the planner, and in lockstep out of the tick. Now a TrajectoryError."""
    limits = MoveLimits(vmax, amax, 0.0, 0.3)
    with pytest.raises(TrajectoryError, match="too small"):
        plan_move(0.0, 0.1, 0.0, 0.0, 0.15, limits)


def _one_by_one(t0_s, p0, v0, a0, target_m, limits, duration_s=None):
    """The replan search before the array screen: each duration tried in turn with ``_inside``."""
    from daemon.control.trajectory import _inside, _replan_peaks

    t_rr = rest_to_rest_duration_s(target_m - p0, limits.velocity_m_per_s, limits.accel_m_per_s2,
                                   limits.min_duration_s)
    v_lim, a_lim = _replan_peaks(v0, a0, limits)
    seg = QuinticSegment()
    T = max(0.25 * t_rr, limits.min_duration_s, duration_s or 0.0, 0.01)
    for _ in range(60):
        seg.set(t0_s, T, p0, v0, a0, target_m)
        if _inside(seg, v_lim, a_lim, limits):
            return seg
        T *= 1.08
    return None


@settings(max_examples=300, deadline=None)
@given(p0=st.floats(0.02, 0.28), first=st.floats(0.02, 0.28), frac=st.floats(0.02, 0.9),
       target=st.floats(0.02, 0.28), slow=st.booleans())
@example(p0=0.150, first=0.152, frac=0.3, target=0.150, slow=False)  # the 50 Hz tracking case
def test_replan_screen_finds_the_plan_the_one_by_one_search_finds(p0, first, frac, target, slow):
    """``plan_move`` screens its candidate durations as one array before trying each: it must keep
    every candidate the one-by-one search would take, so the replan is exactly the same quintic."""
    limits = MoveLimits(0.25, 3.0, 0.01, 0.29)
    move = plan_move(0.0, p0, 0.0, 0.0, first, limits)
    t = frac * move.t_end_s
    p, v, a = move.state_at(t)
    assume(v != 0.0 or a != 0.0)  # at rest: the exact rest-to-rest plan, no search
    want = _one_by_one(t, p, v, a, target, limits, 0.5 if slow else None)
    got = plan_move(t, p, v, a, target, limits, 0.5 if slow else None, current=move)
    if want is None:  # stop first, then go (or finish the running move): not the screened path
        assert got.second is not None
        return
    assert got.second is None
    s = got.first
    assert (s.duration_s, s.c0, s.c1, s.c2, s.c3, s.c4, s.c5) == \
        (want.duration_s, want.c0, want.c1, want.c2, want.c3, want.c4, want.c5)
