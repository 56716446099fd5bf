"""One quintic move on one axis through the daemon's control loop, recorded.

The loop (``daemon/runtime/loop.py``) does the ticking, the supervision and the control; this module
only says what to do and when: bring the axis to the start and let it settle, hold, hand the loop a
planned move of the given duration, hold, and record every tick. Every other configured axis is
enabled and held by its own controller, so a multi-axis backend is exercised the way the daemon
drives it. In lockstep the recording is read from the axis's controller after each tick (every
column); in real time from the telemetry ring (the columns the row carries; the rest NaN).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from daemon.config import CompareExperiment
from daemon.control.controllers import ControlGains
from daemon.experiments.record import Recording
from daemon.experiments.session import ExperimentAborted, Session
from daemon.runtime.telemetry import HEAD_PIN, axis_column


@dataclass(frozen=True, slots=True)
class MovePlan:
    start_m: float
    target_m: float
    duration_s: float
    hold_before_s: float
    hold_after_s: float

    @property
    def total_s(self) -> float:
        return self.hold_before_s + self.duration_s + self.hold_after_s

    @classmethod
    def from_experiment(cls, e: CompareExperiment) -> MovePlan:
        return cls(e.start_m, e.start_m + e.distance_m, e.duration_s, e.hold_before_s, e.hold_after_s)


def run_move(ses: Session, plan: MovePlan, gains: ControlGains | None = None, settle_s: float = 0.3,
             fresh_sample_first: bool = True) -> Recording:
    """Hold at the start, move, hold; every other axis holds its position.

    Before recording, the axis is brought to ``plan.start_m`` (if the backend does not start it
    there) and left ``settle_s`` to come to rest, so both controllers start from the same state.
    ``fresh_sample_first``: see ``Session.preflight`` (the compare move starts at once on the plant
    opened for it; near-limit spends the disabled period first, as their figures of record did).
    """
    ses.preflight(fresh_sample_first)
    if gains is not None:
        ses.set_gains(gains)
    ses.approach(plan.start_m, settle_s)
    if not ses.simulated:
        return _run_move_realtime(ses, plan)
    dt = ses.dt_s
    n = int(round(plan.total_s / dt)) + 1
    rec = Recording(n)
    t_move = ses.next_t() + plan.hold_before_s
    moved = None
    ax, slot, truth = ses.control, ses.slot, ses.truth
    for _ in range(n):
        if moved is None and ses.next_t() >= t_move - 0.5 * dt:
            moved = ses.plan_move(plan.target_m, ses.next_t(), plan.duration_s)
            ses.post(moved)
        tv = truth() if truth is not None else None  # the plant at the instant of the sample the tick reads
        ses.step()
        if moved is not None and moved.done and not moved.ok:
            raise ExperimentAborted(f"axis {ses.axis_name}: the move was not taken ({moved.reason})")
        # What the controller saw and commanded at that tick.
        rec.add(ax.t_s, ax, slot.p_head_Pa, slot.p_rod_Pa, tv)
    return rec


#: Recording column <- telemetry field of the axis (real time: what the row carries).
_FROM_ROW = {"x_d": "desired_position_m", "v_d": "desired_velocity_m_per_s", "x": "position_m",
             "v_hat": "velocity_m_per_s", "acc_hat": "accel_m_per_s2", "f_coulomb_hat": "friction_N",
             "f_applied": "force_N", "p_head": "p_head_Pa", "p_rod": "p_rod_Pa", "current": "current_A"}


def _run_move_realtime(ses: Session, plan: MovePlan) -> Recording:
    """Real time: the loop runs on its thread; the move is handed over ahead of its start time and
    the rows are read from the telemetry ring as they come."""
    ring = ses.loop.telemetry
    cursor = ring.written
    chunks = []
    pm = ses.plan_move(plan.target_m, ses.clock.now_s() + ses.cfg.loop.target_apply_margin_s + plan.hold_before_s,
                       plan.duration_s)
    t0 = pm.t_apply_s - plan.hold_before_s
    t_end = t0 + plan.total_s
    ses.post(pm)
    while True:
        ses.until(min(ses.loop.t_s + 0.05, t_end + ses.dt_s))
        rows, cursor, lost = ring.read(cursor)
        if lost:
            raise ExperimentAborted(f"{lost} telemetry rows were lost: the recording would have gaps")
        chunks.append(rows)
        if pm.done and not pm.ok:
            raise ExperimentAborted(f"axis {ses.axis_name}: the move was not taken ({pm.reason})")
        if rows.size and rows[-1, HEAD_PIN["t_s"]] >= t_end:
            break
        time.sleep(0.0)
    rows = np.concatenate(chunks)
    t = rows[:, HEAD_PIN["t_s"]]
    keep = (t >= t0 - 0.5 * ses.dt_s) & (t <= t_end + 0.5 * ses.dt_s)
    rows = rows[keep]
    rec = Recording(len(rows))
    rec.n = len(rows)
    rec.data["t"][:] = rows[:, HEAD_PIN["t_s"]]
    for col, fld in _FROM_ROW.items():
        rec.data[col][:] = rows[:, axis_column(ses.index, fld)]
    rec.sample_dt_s = rows[:, axis_column(ses.index, "observer_dt_s")].copy()
    return rec


__all__ = ["MovePlan", "run_move"]
