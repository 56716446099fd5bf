"""Events from the tick: a preallocated ring of small records, drained off the tick.

The tick records what happened (a state change, a fault, a move taking effect, an axis in
position) as ints and floats in parallel preallocated arrays; the supervisor thread drains them,
turns them into ``api.Event`` objects with formatted messages, logs them and hands them to
listeners. ``detail`` slots hold references to strings that already exist (a device's fault
reason, a HAL exception's text made on the fault path), never strings made for the event.
"""

from __future__ import annotations

import enum
from array import array


class TickEvent(enum.IntEnum):
    STATE = 1          # axis, code = new AxisState
    FAULT = 2          # axis (-1: machine), code = FaultCode, a, b, detail
    APPLIED = 3        # serial: a planned move took effect (a = planned end time, b = apply time)
    LATE = 4           # serial: the tick got a planned move after its start time; not applied
    AXIS_IN_POSITION = 5  # serial, axis, a = final error m, b = settle time s, c = peak following error m
    IN_POSITION = 6    # serial: every axis of the target is in position (a = time from apply, s)
    ABORTED = 7        # serial, code = AbortReason (NOT_SETTLED: a = the axis's error, m)
    RESET = 8          # axis, code = 1 when the axis left FAULT, 0 when the fault persists
    COMMAND = 9        # code = command kind, axis, a = 1 ok / 0 refused


class AbortReason(enum.IntEnum):
    SUPERSEDED = 1
    DISABLED = 2
    FAULT = 3
    STOPPING = 4
    NOT_SETTLED = 5  # the reference ended targets.in_position_timeout_s ago and the axis is not in position


class EventRing:
    __slots__ = ("capacity", "written", "kind", "axis", "code", "serial", "t_s", "a", "b", "c", "detail")

    def __init__(self, capacity: int = 4096) -> None:
        self.capacity = capacity
        self.written = 0
        self.kind = array("i", bytes(4 * capacity))
        self.axis = array("i", bytes(4 * capacity))
        self.code = array("i", bytes(4 * capacity))
        self.serial = array("q", bytes(8 * capacity))
        self.t_s = array("d", bytes(8 * capacity))
        self.a = array("d", bytes(8 * capacity))
        self.b = array("d", bytes(8 * capacity))
        self.c = array("d", bytes(8 * capacity))
        self.detail: list[str] = [""] * capacity

    def record(self, kind: int, t_s: float, axis: int = -1, code: int = 0, serial: int = 0,
               a: float = 0.0, b: float = 0.0, c: float = 0.0, detail: str = "") -> None:
        i = self.written % self.capacity
        self.kind[i] = kind
        self.axis[i] = axis
        self.code[i] = code
        self.serial[i] = serial
        self.t_s[i] = t_s
        self.a[i] = a
        self.b[i] = b
        self.c[i] = c
        self.detail[i] = detail
        self.written += 1

    def drain(self, cursor: int) -> tuple[list[tuple], int, int]:
        """Records since ``cursor`` as tuples (kind, t_s, axis, code, serial, a, b, c, detail),
        the new cursor, and how many were overwritten before being read."""
        end = self.written
        lost = 0
        if end - cursor > self.capacity - 1:
            lost = end - cursor - (self.capacity - 1)
            cursor += lost
        out = []
        for r in range(cursor, end):
            i = r % self.capacity
            out.append((self.kind[i], self.t_s[i], self.axis[i], self.code[i], self.serial[i],
                        self.a[i], self.b[i], self.c[i], self.detail[i]))
        return out, end, lost
