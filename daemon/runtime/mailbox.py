"""What other threads post to the tick, and how the tick answers.

The mailbox is a ``collections.deque``: ``append`` from any thread and ``popleft`` in the tick are
atomic under the GIL and never block, so the tick takes what is there and never waits. Each
message carries its own ``done``/``ok``/``reason`` fields that the tick sets; the poster polls
them (a 1 ms sleep loop off the tick) rather than the tick signalling a condition variable, so
the tick never takes a lock another thread may hold.
"""

from __future__ import annotations

import enum

from daemon.control.trajectory import Trajectory


class Reply:
    """Filled in by the tick; ``done`` is set last."""

    __slots__ = ("done", "ok", "reason", "retry")

    def __init__(self) -> None:
        self.done = False
        self.ok = False
        self.reason = ""
        self.retry = False  # refused by a race with the tick, not on its merits: plan again

    def finish(self, ok: bool, reason: str = "", retry: bool = False) -> None:
        self.ok = ok
        self.reason = reason
        self.retry = retry
        self.done = True


class ApplyMove(Reply):
    """Planned trajectories for some axes, to take effect at the first tick at or after ``t_apply_s``.

    ``then_disable``: a controlled stop; each axis goes DISABLED when its trajectory ends.
    ``expect_serials``: the active target serial of each axis when the plan was made; if the tick
    finds another one (a newer move or a state change slipped in), the plan is stale: LATE.
    """

    __slots__ = ("serial", "axes", "trajectories", "t_apply_s", "then_disable", "expect", "t_applied_s")

    def __init__(self, serial: int, axes: tuple[int, ...], trajectories: tuple[Trajectory, ...],
                 t_apply_s: float, expect: tuple[tuple[int, int], ...], then_disable: bool = False) -> None:
        super().__init__()
        self.serial = serial
        self.axes = axes
        self.trajectories = trajectories
        self.t_apply_s = t_apply_s
        self.then_disable = then_disable
        self.expect = expect  # (axis index, state-generation) pairs the plan assumed
        self.t_applied_s = -1.0  # set by the tick that applied it (a plan that came late: after t_apply_s)


class CommandKind(enum.IntEnum):
    ENABLE = 1
    DISABLE = 2      # immediate for a holding axis; a moving one needs an ApplyMove(then_disable)
    RESET = 3
    SELECT = 4       # arg: ControllerKind
    PLAN = 5         # lockstep only: the tick plans ``arg`` (a callable returning an ApplyMove or a reason)
    GAINS = 6        # arg: ControlGains for this run (gain search, commissioning); at rest only
    OPEN_LOOP = 7    # arg: a preset current reference (``current_at(t_s)``), or None to hold closed loop again


class Command(Reply):
    __slots__ = ("kind", "axis", "arg", "result")

    def __init__(self, kind: CommandKind, axis: int = -1, arg: object = None) -> None:
        super().__init__()
        self.kind = kind
        self.axis = axis  # -1: every axis
        self.arg = arg
        self.result: object = None
