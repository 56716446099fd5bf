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

import select
import threading
import time
from collections.abc import Sequence

import hal
from daemon.config import DaemonConfig, load_config
from daemon.runtime.loop import ControlLoop
from daemon.runtime.mailbox import Command, CommandKind
from daemon.timing.clock import LockstepClock, RealTimeClock
from hal.backends.emulator import EmulatorBackend
from plant_emulator.params import load_plant_params
from plant_emulator.udp_face.server import EmulatorServer

_RESOLUTION_M = 25e-6  # the emulator backend's default calibration (hal/calibration.py)


class TickRig:
    """``rig.step()`` = one SENSOR frame in, one ``ControlLoop.tick``, its COMMAND taken."""

    def __init__(self, axes: Sequence[str] = ("x", "y"), start_m: float = 0.15,
                 cfg: DaemonConfig | None = None, tick_socket: bool = True, realtime: bool = False) -> None:
        """``tick_socket``: the backend's tick I/O through ``TickSocket`` (its default where
        available) or through the socket's own methods (``EmulatorBackend.use_tick_socket``).

        ``realtime``: the loop keeps the daemon's ``RealTimeClock`` (real-time semantics, the wake
        and compute histograms) on a simulated time base, and ``run(ticks)`` runs the daemon's own
        ``ControlLoop.run``: the clock's "sleep" is where the rig takes the COMMAND and sends the
        next SENSOR frame, and it advances the time base to the deadline, so the loop thread's
        whole path (``wait_next``, ``tick``, ``end_compute``, the overrun streak) runs in this
        thread, one tick per period, without sleeping."""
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
        self._rx_socks = [self.backend._sock]
        self.realtime = realtime
        self._now_ns = 0  # the real-time clock's simulated time base (``realtime``)
        self._ticked = False
        self.clock: LockstepClock | RealTimeClock = (
            RealTimeClock(self.cfg.sample_period_s, time_ns=self._time_ns, sleep=self._sleep) if realtime
            else LockstepClock(self.cfg.sample_period_s))
        self.loop = ControlLoop(self.cfg, self.backend, self.clock)
        self.positions_counts = [round(start_m / _RESOLUTION_M)] * len(self.axes)
        self._t0_ns = time.monotonic_ns()

    def step(self) -> None:
        if self.realtime:
            self.run(1)
            return
        self.send_frame()
        self.loop.tick(self.clock.wait_next())
        self.after_tick()

    # -- ``realtime``: the daemon's ControlLoop.run on a simulated time base ------------------------
    _COMPUTE_NS = 20_000  # what each reading of the clock advances it: the tick takes time to run

    def _time_ns(self) -> int:
        self._now_ns += self._COMPUTE_NS
        return self._now_ns

    def _sleep(self, s: float) -> None:
        """The clock sleeps until its deadline: the emulator takes the last COMMAND and sends the
        SENSOR frame of the instant the loop wakes at."""
        self._now_ns += int(s * 1e9 + 0.5) - self._COMPUTE_NS  # the next reading is the deadline
        if self._ticked:
            self.after_tick()
        self.send_frame()
        self._ticked = True

    def run(self, ticks: int) -> None:
        """``ticks`` ticks of ``ControlLoop.run`` (``realtime`` only). The run ends, as the daemon's
        does, with ``backend.safe()``; the next one takes up the same deadlines."""
        if not self.realtime:
            raise RuntimeError("TickRig.run needs TickRig(realtime=True)")
        clock = self.clock
        self.loop.run(until_s=(clock.tick_index + ticks + 0.5) * clock.period_s)

    def send_frame(self) -> None:
        """The emulator's SENSOR frame of the next instant (1 ms after the last), from its socket."""
        srv = self.server
        srv.frame_seq += 1
        srv.t_ns = self._t0_ns + srv.frame_seq * 1_000_000
        for k, c in enumerate(self.positions_counts):
            srv._pos[k] = c  # the reading; status and pressures stay the plant's first
        srv._emit(truth=False)
        # Loopback delivers a datagram in the send as a rule, but a busy machine can defer it to
        # ksoftirqd: the tick would then find no frame, take another path and hold other values.
        select.select(self._rx_socks, (), (), 1.0)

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


def settle_free_lists(floats_only: bool = False) -> None:
    """Fill CPython's free lists to their caps with blocks of this line, before a snapshot.

    A float, tuple, list or dict that is freed goes on its type's free list while that has room,
    and tracemalloc counts it as allocated there, charged to the line that first allocated it; the
    next object of its type takes it back without a new allocation (so it keeps that line). How
    many wait on each list depends on the last tick's data; filled to the cap by this line (outside
    the tick's code), both snapshots hold the same. Call it after the collector's last full pass:
    ``gc.collect()`` of the oldest generation empties every free list. Caps: CPython 3.11's
    (floats 100, tuples of 1..19 items 2000 each, lists 80, dicts and their keys 80)."""
    junk: list = [float(i) + 0.5 for i in range(300)]
    if not floats_only:
        for n in range(1, 20):
            junk.append([tuple(range(i, i + n)) for i in range(2100)])
        junk.append([[i] for i in range(200)])
        junk.append([{i: i} for i in range(200)])
    del junk


def _run(rig: TickRig, ticks: int) -> None:
    if rig.realtime:
        rig.run(ticks)
    else:
        for _ in range(ticks):
            rig.step()


def tick_allocations(rig: TickRig, ticks: int = 10_000, away_m: Sequence[float] = (0.18, 0.12),
                     home_m: Sequence[float] = (0.16, 0.14), hold_s: float = 2.0, move: bool = True) -> dict:
    """Run ``ticks`` ticks under tracemalloc and say what they left allocated, line by line.

    The window starts with every axis holding at ``home_m``, ``hold_s`` after a move there from
    ``away_m``. ``move``: inside the window it moves to ``away_m``, rests half a second and moves
    back (planned inside it, ``ticks`` minus the rest and one hold split between the moves), and
    ends holding as it began; otherwise it holds throughout. ``net_blocks`` is what the tick's code
    (``TICK_CODE``) holds after the window beyond what it held before: zero for a tick that keeps
    nothing. ``total_blocks`` is the same over all code, the rig's included. ``moved``: lines whose
    count changed (file:line, blocks, bytes), largest first; a float that a tick replaces may come
    off a free list with another line's charge (see ``settle_free_lists``), so one line can gain
    what another loses and net nothing.

    Holding, the count is exact: tracing starts before the move the window's state comes from (an
    object made before tracing and freed inside the window would look like a new one in its place),
    a few ticks each followed by ``settle_free_lists`` put every float in circulation under
    tracing, and the free lists are full of the harness's blocks at both snapshots. With moves in
    the window a float or two more or fewer can remain (measured: -1 to +3 over all code, always
    24-byte floats): the control code holds some values in a fresh float in one state and in a
    shared one (a constant, another attribute's) in another, and which one a move leaves at the
    end depends on the ticks the VM stalled. ``unreachable``: objects ``gc.collect()`` found after
    the run with the collector off during it: reference cycles the ticks made (zero: the tick makes
    none). ``peak_bytes``: the
    high-water mark of what one tick had allocated at once beyond what it started with (transient:
    ints above 256 from ``struct.unpack_from``, the clock's nanoseconds)."""
    import fnmatch
    import gc
    import tracemalloc

    period_s = rig.cfg.sample_period_s
    rest_s = 0.5
    move_s = (ticks * period_s - rest_s - hold_s) / 2.0
    move_ticks, rest_ticks, hold_ticks = round(move_s / period_s), round(rest_s / period_s), round(hold_s / period_s)
    flush = 20
    was_tracing = tracemalloc.is_tracing()
    rig.move(away_m, duration_s=move_s)  # untraced: the traced move below replaces it
    _run(rig, move_ticks + rest_ticks)
    gc.collect()
    gc.disable()
    try:
        tracemalloc.start(1)
        settle_free_lists(floats_only=True)  # the move below takes no float made before tracing
        rig.move(home_m, duration_s=move_s)
        _run(rig, move_ticks + hold_ticks - flush)
        for _ in range(flush):
            _run(rig, 1)
            settle_free_lists(floats_only=True)
        settle_free_lists()
        before = tracemalloc.take_snapshot()
        n0 = rig.loop.tick_count + 1  # a new int: the harness holds none of the tick's
        # The window, tick k: the move away planned before tick 0, the move home before tick
        # k_home; one tick in a hundred alone, for its high-water mark (reset_peak costs a little).
        k_home = move_ticks + rest_ticks
        stops = sorted(set(range(0, ticks, 100)) | {k_home, ticks})
        peak = 0
        k = 0
        if move:
            rig.move(away_m, duration_s=move_s)
        for stop in stops[1:]:
            if move and k == k_home:
                rig.move(home_m, duration_s=move_s)
            if k % 100 == 0:
                start, _ = tracemalloc.get_traced_memory()
                tracemalloc.reset_peak()
                _run(rig, 1)
                _, high = tracemalloc.get_traced_memory()
                peak = max(peak, high - start)
                k += 1
            if stop > k:
                _run(rig, stop - k)
            k = stop
        assert rig.loop.tick_count + 1 - n0 == ticks, "the window ran another number of ticks"
        settle_free_lists()
        after = tracemalloc.take_snapshot()
        if not was_tracing:
            tracemalloc.stop()
        unreachable = gc.collect()
    finally:
        gc.enable()
    # All code but tracemalloc's and this function's own locals (the peak sampling's ints).
    code = tick_allocations.__code__
    own = {(code.co_filename, line) for _, _, line in code.co_lines()}
    lines = [(st.traceback[0].filename, st.traceback[0].lineno, st.count_diff, st.size_diff)
             for st in after.compare_to(before, "lineno")
             if st.count_diff and st.traceback[0].filename != tracemalloc.__file__]
    lines = [g for g in lines if (g[0], g[1]) not in own]
    tick_code = [g for g in lines if any(fnmatch.fnmatch(g[0], pattern) for pattern in TICK_CODE)]
    moved = sorted(((f"{f}:{n}", c, b) for f, n, c, b in lines), key=lambda g: -abs(g[1]))
    return {"ticks": ticks, "net_blocks": sum(g[2] for g in tick_code),
            "total_blocks": sum(g[2] for g in lines), "moved": moved,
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
