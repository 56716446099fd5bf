"""The daemon's tick on the ``emulator`` backend in real-time mode, stepped by hand in one thread.

``TickRig`` opens a real ``EmulatorBackend`` against the real emulator server (its handshake: info,
HELLO, first frame), then stops that server's loop and steps its I/O by hand: before each tick the
server sends one SENSOR frame, after it the server takes the COMMAND the tick sent (its own
``drain``). The plant does not run: the "plant" is a perfect one, each axis's sensor reads the
reference position of the tick before (counts of 25 um), the status and pressures are those of the
plant's first reading. So every tick runs the backend's receive path
(one fresh frame), the control step of both axes, supervision, the write and the telemetry row,
with no sleeping, no second thread and no plant arithmetic in the way: what a tracemalloc count
or a per-tick profile of the tick wants. Used by ``tests/daemon/runtime/test_tick_cost.py``
and ``bench/tick_cost.py``. Not a benchmark itself (the leading underscore).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence

import hal
from daemon.config import DaemonConfig, load_config
from daemon.runtime.loop import ControlLoop
from daemon.runtime.mailbox import Command, CommandKind
from daemon.timing.clock import LockstepClock
from hal.backends.emulator import EmulatorBackend
from plant_emulator.params import load_plant_params
from plant_emulator.udp_face.server import EmulatorServer

_RESOLUTION_M = 25e-6  # the emulator backend's default calibration (hal/calibration.py)


class TickRig:
    """``rig.step()`` = one SENSOR frame in, one ``ControlLoop.tick``, its COMMAND taken."""

    def __init__(self, axes: Sequence[str] = ("x", "y"), start_m: float = 0.15,
                 cfg: DaemonConfig | None = None, tick_socket: bool = True) -> None:
        """``tick_socket``: the backend's tick I/O through ``TickSocket`` (its default where
        available) or through the socket's own methods (``EmulatorBackend.use_tick_socket``)."""
        self.cfg = cfg or load_config(None, ["hal.backend=emulator"])
        self.axes = tuple(axes)
        self.server = EmulatorServer(load_plant_params(), self.axes, "127.0.0.1", 0, lockstep=False,
                                     watchdog_ms=10_000.0, seed=1)
        # The real server answers the backend's handshake, then leaves the socket to the rig.
        th = threading.Thread(target=self.server.run, name="rig-emulator", daemon=True)
        th.start()
        saved = EmulatorBackend.use_tick_socket
        EmulatorBackend.use_tick_socket = tick_socket
        try:
            self.backend = hal.open_backend("emulator", list(self.axes),
                                            {"port": self.server.port, "timeout_ms": 1000.0},
                                            self.cfg.sample_period_s)
        finally:
            EmulatorBackend.use_tick_socket = saved
            self.server.stop()
            th.join(5.0)
        peer = self.server.peer
        assert peer is not None, "the emulator saw no HELLO"
        self.peer = peer
        self.clock = LockstepClock(self.cfg.sample_period_s)
        self.loop = ControlLoop(self.cfg, self.backend, self.clock)
        self.positions_counts = [round(start_m / _RESOLUTION_M)] * len(self.axes)
        self._t0_ns = time.monotonic_ns()

    def step(self) -> None:
        self.send_frame()
        self.loop.tick(self.clock.wait_next())
        self.after_tick()

    def send_frame(self) -> None:
        """The emulator's SENSOR frame of the next instant (1 ms after the last), from its socket."""
        srv = self.server
        srv.frame_seq += 1
        srv.t_ns = self._t0_ns + srv.frame_seq * 1_000_000
        for k, c in enumerate(self.positions_counts):
            srv._pos[k] = c  # the reading; status and pressures stay the plant's first
        srv._emit(truth=False)

    @property
    def seq(self) -> int:
        """The sequence number of the last frame sent."""
        return self.server.frame_seq

    def after_tick(self) -> None:
        """Take the tick's COMMAND; the perfect plant: next the sensor reads this tick's reference."""
        self.server.drain(time.monotonic_ns())
        for k, slot in enumerate(self.loop.slots):
            if slot.command.enable:
                self.positions_counts[k] = round(slot.ctrl.trajectory.position_m / _RESOLUTION_M)

    def enable(self) -> None:
        """INIT -> DISABLED -> ENABLED (three ticks)."""
        self.step()
        self.loop.post(Command(CommandKind.ENABLE))
        self.step()
        self.step()
        states = [s.state for s in self.loop.slots]
        if any(s.fault_code for s in self.loop.slots):
            raise RuntimeError(f"the rig's axes faulted on enable: {[s.fault_code for s in self.loop.slots]}")
        if states != [2] * len(self.axes):  # AxisState.ENABLED
            raise RuntimeError(f"the rig's axes did not enable: states {states}")

    def move(self, targets_m: Sequence[float], duration_s: float | None = None) -> float:
        """Start a planned move of every axis now (off the tick); returns when it ends (loop time)."""
        t = self.loop.t_s
        t_end = t
        for slot, x in zip(self.loop.slots, targets_m, strict=True):
            traj = slot.ctrl.plan(x, t + self.cfg.sample_period_s, duration_s)
            slot.ctrl.follow(traj)
            t_end = max(t_end, traj.t_end_s)
        return t_end

    def faults(self) -> list[int]:
        return [s.fault_code for s in self.loop.slots]

    def close(self) -> None:
        self.backend.close()
        self.server.close()

    def __enter__(self) -> TickRig:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# -- what a tick leaves behind ------------------------------------------------------------------------
#: The tick's own code: the lines an allocation is charged to (the rig's and the tools' are not).
TICK_CODE = ("*/daemon/*", "*/hal/*")


def _settle_free_lists() -> None:
    """Fill CPython's float free list to its cap (100) before a snapshot. tracemalloc counts a float
    on the free list as allocated, and how many wait there at the end of a tick depends on the
    tick's data; filled to the cap by floats of this line, both snapshots hold the same number."""
    junk = [float(i) + 0.5 for i in range(300)]
    del junk


def tick_allocations(rig: TickRig, ticks: int = 10_000, warmup: int = 2_000) -> dict:
    """Run ``ticks`` ticks under tracemalloc and say what they left allocated, line by line.

    ``growth``: (file:line, blocks, bytes) of every line of the tick's code (``TICK_CODE``) that
    holds more blocks after the run than before it, largest first; ``net_blocks`` their sum with the
    lines that hold fewer. A block per tick shows as ``ticks`` blocks; a value that a tick replaces
    (a float attribute: the new value can come from another line than the old) moves a block from
    line to line and nets to nothing. ``unreachable``: objects ``gc.collect()`` found after the run
    with the collector off during it: reference cycles the ticks made (zero: the tick makes none).
    ``peak_bytes``: the high-water mark of what one tick had allocated at once beyond what it
    started with (transient: ints above 256 from ``struct.unpack_from``, the clock's nanoseconds)."""
    import gc
    import tracemalloc

    was_tracing = tracemalloc.is_tracing()
    gc.collect()
    gc.disable()
    try:
        tracemalloc.start(1)
        keep = [tracemalloc.Filter(True, pattern) for pattern in TICK_CODE]
        for _ in range(warmup):
            rig.step()
        _settle_free_lists()
        before = tracemalloc.take_snapshot().filter_traces(keep)
        peak = 0
        for k in range(ticks):
            if k % 100 == 0:  # a tick's own high-water mark, sampled (reset_peak costs a little)
                start, _ = tracemalloc.get_traced_memory()
                tracemalloc.reset_peak()
                rig.step()
                _, high = tracemalloc.get_traced_memory()
                peak = max(peak, high - start)
            else:
                rig.step()
        _settle_free_lists()
        after = tracemalloc.take_snapshot().filter_traces(keep)
        if not was_tracing:
            tracemalloc.stop()
        unreachable = gc.collect()
    finally:
        gc.enable()
    stats = after.compare_to(before, "lineno")
    growth = [(f"{s.traceback[0].filename}:{s.traceback[0].lineno}", s.count_diff, s.size_diff)
              for s in stats if s.count_diff > 0]
    growth.sort(key=lambda g: -g[1])
    return {"ticks": ticks, "net_blocks": sum(s.count_diff for s in stats), "growth": growth,
            "unreachable": unreachable, "peak_bytes": peak, "faults": rig.faults()}


def tick_exceptions(rig: TickRig, ticks: int = 1_000, no_frame_every: int = 0) -> list[str]:
    """Every exception raised (and caught) anywhere inside ``ticks`` ticks, as "file:line function:
    type". A ``sys.settrace`` tracer sees an exception in each frame it passes through, C calls
    included (a socket's ``BlockingIOError``); only the ticks are traced, not the rig's own work.
    ``no_frame_every`` = n: every n-th tick finds no new frame (the emulator's clock a little behind
    the loop's, as it is at times in real time)."""
    import sys

    seen: list[str] = []

    def tracer(frame, event, arg):
        if event == "exception":
            seen.append(f"{frame.f_code.co_filename}:{frame.f_lineno} {frame.f_code.co_name}: {arg[0].__name__}")
        return tracer

    loop, clock, b = rig.loop, rig.clock, rig.backend
    # A frame overdue in real time (two periods) makes the backend probe with a receive that may
    # raise: right on a link gone quiet, wrong here, where a stall of this busy VM between two
    # hand-stepped ticks is no late frame. The rig has no real-time schedule to be late against.
    overdue_s, b._overdue_s = b._overdue_s, 3600.0
    try:
        for k in range(ticks):
            if not no_frame_every or k % no_frame_every != no_frame_every - 1:
                rig.send_frame()
            sys.settrace(tracer)
            try:
                loop.tick(clock.wait_next())
            finally:
                sys.settrace(None)
            rig.after_tick()
    finally:
        b._overdue_s = overdue_s
    return seen


def tick_gil_handoffs(rig: TickRig, ticks: int = 100, switch_interval_s: float = 0.02) -> int:
    """In how many of ``ticks`` ticks another thread ran Python: one that waits for the GIL all
    through each tick (it spins, counting, whenever it holds it). A tick that releases the GIL (any
    ``socket`` method, ``fcntl.ioctl``) hands it over there and then; one that keeps it lets the
    other in only when its switch interval runs out, 20 ms here, far longer than a tick."""
    import sys

    count = [0]
    go, stop = threading.Event(), threading.Event()

    def spinner() -> None:
        while not stop.is_set():
            go.wait(1.0)
            while go.is_set():
                count[0] += 1

    old = sys.getswitchinterval()
    th = threading.Thread(target=spinner, name="rig-spinner", daemon=True)
    th.start()
    sys.setswitchinterval(switch_interval_s)
    handed = 0
    try:
        for _ in range(ticks):
            rig.send_frame()
            go.set()
            time.sleep(0.001)  # the spinner takes the GIL; when we want it back it waits for it
            c0 = count[0]
            rig.loop.tick(rig.clock.wait_next())
            if count[0] != c0:
                handed += 1
            go.clear()
            rig.after_tick()
    finally:
        sys.setswitchinterval(old)
        stop.set()
        go.clear()
        th.join(5.0)
    return handed
