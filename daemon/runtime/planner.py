"""Plans moves for the tick, off the tick.

A target is planned from each axis's *desired* state at a start time a few milliseconds ahead
(``target_apply_margin_s``), so a new target during a move replans smoothly from where the
reference will be when the new plan takes over (paper section VI-A's quintic, ``plan_move``).
Planning reads the running trajectory without writing to it (``Trajectory.state_at``), so it is
safe on any thread. The result is an ``ApplyMove`` for the tick's mailbox; the tick checks that
nothing changed meanwhile (each axis's ``gen``) and that the start time has not passed.

A target is refused while the machine is FAULT (any axis in FAULT, even one the target does not
name: the blade's axes move together or not at all), and when its plan is not finite or longer
than ``targets.max_move_time_s`` (a slow velocity over a long distance). The tick re-checks the
machine state when it applies the plan.
"""

from __future__ import annotations

import dataclasses
import math
import threading

from daemon.control.trajectory import TrajectoryError
from daemon.runtime.api import TargetRequest
from daemon.runtime.mailbox import ApplyMove
from daemon.runtime.states import AxisState

_CONTROLLED = (int(AxisState.ENABLED), int(AxisState.MOVING))
_FAULT = int(AxisState.FAULT)


def machine_fault_reason(slots) -> str:
    """Why nothing may move while the machine is FAULT, or "" if no axis is in FAULT."""
    faulted = [s.name for s in slots if s.state == _FAULT]
    if not faulted:
        return ""
    return f"the machine is FAULT (axis {', '.join(faulted)} in FAULT): reset first"


def _segments_finite(traj) -> bool:
    for seg in (traj.first, traj.second):
        if seg is None:
            continue
        for v in (seg.t0_s, seg.duration_s, seg.c0, seg.c1, seg.c2, seg.c3, seg.c4, seg.c5, seg.end_position_m):
            if not math.isfinite(v):
                return False
    return True


class Planner:
    def __init__(self, loop) -> None:
        self.loop = loop
        self.lock = threading.Lock()  # one plan at a time: two plans from one state would race
        self._index = {s.name: s.index for s in loop.slots}
        self.max_move_time_s = loop.cfg.targets.max_move_time_s

    def plan_target(self, req: TargetRequest, t_apply_s: float, serial: int) -> ApplyMove | str:
        """An ``ApplyMove`` for ``req`` starting at ``t_apply_s``, or the reason it cannot be."""
        slots = self.loop.slots
        fault = machine_fault_reason(slots)
        if fault:
            return fault
        axes, trajs, expect = [], [], []
        for name, x_m in req.positions_m.items():
            idx = self._index.get(name)
            if idx is None:
                return f"unknown axis {name!r}"
            slot = slots[idx]
            gen, state = slot.gen, slot.state  # read gen first: a change after it shows as stale
            if state not in _CONTROLLED:
                return f"axis {name} is {AxisState(state).name}" + (": reset first" if state == AxisState.FAULT
                                                                  else ": enable it first")
            limits = slot.ctrl.limits
            if req.max_velocity_m_per_s is not None:
                limits = dataclasses.replace(limits, velocity_m_per_s=min(limits.velocity_m_per_s,
                                                                          req.max_velocity_m_per_s))
            try:
                traj = slot.ctrl.plan(x_m, t_apply_s, req.move_time_s, limits)
            except TrajectoryError as err:
                return f"axis {name}: {err}"
            # The last check on the plan itself: the validator's bounds keep it finite, and this
            # keeps it so whatever the limits were (a NaN plan would reach the valve as NaN).
            duration_s = traj.t_end_s - t_apply_s
            if not _segments_finite(traj):
                return f"axis {name}: the planned move is not finite (refused; nothing moved)"
            if not duration_s <= self.max_move_time_s:
                return (f"axis {name}: the planned move takes {duration_s:.6g} s, longer than targets.max_move_time_s "
                        f"= {self.max_move_time_s:g} s (raise max_velocity_m_per_s or shorten the move)")
            axes.append(idx)
            trajs.append(traj)
            expect.append((idx, gen))
        if not axes:
            return "no axis in the target"
        return ApplyMove(serial, tuple(axes), tuple(trajs), t_apply_s, tuple(expect))

    def plan_stop(self, t_apply_s: float) -> ApplyMove | None:
        """A controlled stop of every moving axis, each going DISABLED at rest; None if none moves."""
        axes, trajs, expect = [], [], []
        for slot in self.loop.slots:
            gen, state = slot.gen, slot.state
            if state != AxisState.MOVING:
                continue
            stop = slot.ctrl.plan_hold(t_apply_s)
            if stop is None:
                continue
            axes.append(slot.index)
            trajs.append(stop)
            expect.append((slot.index, gen))
        if not axes:
            return None
        return ApplyMove(0, tuple(axes), tuple(trajs), t_apply_s, tuple(expect), then_disable=True)
