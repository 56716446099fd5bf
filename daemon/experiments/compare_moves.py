"""The compare's moves: the paper's, a second one as demanding, and the near-limit move.

Apart from ``compare`` so that ``near_limit`` (which uses compare's metrics) and ``compare`` (which
runs the near-limit move) do not import each other.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from daemon.config import DaemonConfig
from daemon.experiments.runner import MovePlan

MOVES = ("paper", "demanding", "near-limit")
#: The paper's ideal eq. 32 response on its move, by eq. 33 (section VII).
PAPER_IDEAL_RMS_M = 0.047e-3


def ideal_response_rms_m(cfg: DaemonConfig, plan: MovePlan) -> float:
    """Eq. 33 of the ideal eq. 32 response (x/x_d = w^2/(s^2 + 2 zeta w s + w^2), the design's omega_n
    and zeta) to the move's quintic, sampled like the experiment (exact ZOH discretisation)."""
    from daemon.control.loop_model import zoh
    from daemon.control.metrics import lag_compensated_rms
    from daemon.control.trajectory import QuinticSegment

    e = cfg.experiments.compare
    d = cfg.axes[e.axis].design
    wn, z, dt = d.natural_frequency_rad_s, d.damping_ratio, cfg.sample_period_s
    ad, bd = zoh(np.array([[0.0, 1.0], [-wn * wn, -2.0 * z * wn]]), np.array([0.0, wn * wn]), dt)
    seg = QuinticSegment.plan(plan.hold_before_s, plan.duration_s, 0.0, 0.0, 0.0, plan.target_m - plan.start_m)
    n = int(round(plan.total_s / dt)) + 1
    t = np.arange(n) * dt
    xd = np.empty(n)
    for k in range(n):
        seg.evaluate(min(max(t[k], plan.hold_before_s), plan.hold_before_s + plan.duration_s))
        xd[k] = seg.position_m
    s = np.zeros(2)
    x = np.empty(n)
    for k in range(n):
        x[k] = s[0]
        s = ad @ s + bd * xd[k]
    window = (plan.hold_before_s, plan.hold_before_s + plan.duration_s + e.settle_window_s)
    return lag_compensated_rms(t, x, xd, window, e.max_lag_s)[0]


def demanding_plan(cfg: DaemonConfig) -> MovePlan:
    """The second compare move: 150 mm the other way (retracting: the rod side's area), with the
    transition time whose ideal eq. 32 response gives the paper's 0.047 mm (bisection; eq. 33 of
    that response falls as the move slows). Refused if it would break the axis's limits."""
    from daemon.control.trajectory import rest_to_rest_duration_s
    from daemon.experiments.session import ExperimentRefused

    e = cfg.experiments.compare
    lim = cfg.axes[e.axis].limits
    start, target = min(lim.soft_max_m - 0.07, 0.22), max(lim.soft_min_m + 0.06, 0.07)
    base = MovePlan(start, target, e.duration_s, e.hold_before_s, e.hold_after_s)
    lo, hi = 0.05, 20.0
    for _ in range(40):
        mid = math.sqrt(lo * hi)
        if ideal_response_rms_m(cfg, replace(base, duration_s=mid)) > PAPER_IDEAL_RMS_M:
            lo = mid
        else:
            hi = mid
    plan = replace(base, duration_s=round(hi, 3))
    t_min = rest_to_rest_duration_s(abs(target - start), lim.velocity_m_per_s, lim.accel_m_per_s2)
    if plan.duration_s < t_min:
        raise ExperimentRefused(f"the demanding move needs {plan.duration_s:.3f} s, under the limits' {t_min:.3f} s")
    return plan


def move_plan(cfg: DaemonConfig, move: str) -> MovePlan:
    if move == "paper":
        return MovePlan.from_experiment(cfg.experiments.compare)
    if move == "demanding":
        return demanding_plan(cfg)
    if move == "near-limit":
        from daemon.experiments.near_limit import plan

        s = cfg.experiments.near_limit.model_copy(update={"axis": cfg.experiments.compare.axis})
        return plan(cfg, s)[0]
    raise ValueError(f"unknown move {move!r} (moves: {', '.join(MOVES)})")
