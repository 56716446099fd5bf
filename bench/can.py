"""The CAN path: compute time per tick with the ``can`` backend (two axes), and the bus load.

``can``: the emulator's CAN face runs as its own process in real time (socketcand on 127.0.0.1); this
process runs the daemon's tick on the 1 kHz absolute-deadline clock: ``read()`` (drain and decode the
TPDOs, supervise), the control step of both axes (AFC, holding position), ``write()`` (two RPDOs,
our heartbeat when due, the SYNC). Compute time is wake to end of ``write()``; the backend's share
(read + write) is timed on its own. On the machine the ``socketcan`` interface replaces the
socketcand client's TCP and ASCII parsing, so these figures are an upper bound for the backend.

``can-lockstep``: the lockstep round trip (``write()`` to the TPDOs of that SYNC) between the two
processes, the cost a HIL run pays per tick.

Both print the bus load of the default configuration at 1 kHz on 1 Mbit/s and of some variants.
"""

from __future__ import annotations

import gc
import time

from bench import BenchOptions, benchmark


def _load_table(as_json: bool) -> dict:
    from hal.canopen.options import resolve

    variants = {
        "default (2 axes, INT16 pressures, heartbeats 50 ms)": {},
        "INT32 pressure PVs (CiA 404 0x9130)": {
            "axes": {ax: {"p_head": {"format": "int32"}, "p_rod": {"format": "int32"}} for ax in ("x", "y")}},
        "position speed mapped (0x6030)": {"axes": {ax: {"position": {"velocity": True}} for ax in ("x", "y")}},
        "valve status every SYNC": {"valve_status_every_sync": 1},
        "heartbeats every 20 ms": {"heartbeat_ms": 20, "heartbeat_timeout_ms": 60},
    }
    out = {}
    for name, over in variants.items():
        load = resolve({"interface": "virtual", **over}, ["x", "y"], 1e-3).load  # (over 100 % would raise)
        out[name] = {"worst": load.worst_fraction, "best": load.best_fraction, "frames_per_s": load.frames_per_s}
    one = resolve({"interface": "virtual"}, ["x"], 1e-3).load
    out["one bus per axis"] = {"worst": one.worst_fraction, "best": one.best_fraction, "frames_per_s": one.frames_per_s}
    if not as_json:
        print(resolve({"interface": "virtual"}, ["x", "y"], 1e-3).load.table())
        for name, r in out.items():
            print(f"  {name:52s} {100 * r['worst']:5.1f} % worst, {100 * r['best']:5.1f} % no stuff bits, "
                  f"{r['frames_per_s']:6.0f} frames/s")
    return out


@benchmark("can")
def can_tick(opts: BenchOptions) -> dict:
    import numpy as np

    import hal
    from daemon.config import load_config
    from daemon.control.controllers import ControllerKind
    from daemon.runtime.faults import fault_message
    from daemon.runtime.loop import ControlLoop
    from daemon.runtime.mailbox import Command, CommandKind
    from daemon.timing.clock import RealTimeClock
    from daemon.timing.rt import setup_realtime

    cfg = load_config(None)
    axes = list(cfg.axes)[:2]
    seconds = max(2.0, min(opts.seconds, 15.0))
    rt = setup_realtime()
    # the can backend against the emulator's CAN face in real time (started for the run, stopped on close)
    b = hal.open_backend("can", axes, {"spawn": {"seed": 1}, "lockstep": False}, cfg.sample_period_s)
    # the daemon's tick, as hydrotrack run drives it (supervision and telemetry included); the
    # backend's read() and write() timed inside it by thin wrappers (bench-only instrumentation)
    perf = time.perf_counter_ns
    io = [0]
    read, write = b.read, b.write

    def timed_read():
        t0 = perf()
        try:
            return read()
        finally:
            io[0] += perf() - t0

    def timed_write(commands):
        t0 = perf()
        try:
            write(commands)
        finally:
            io[0] += perf() - t0

    b.read, b.write = timed_read, timed_write
    clock = RealTimeClock(cfg.sample_period_s, busy_wait_s=opts.busy_wait())
    loop = ControlLoop(cfg, b, clock, kind=ControllerKind.AFC)
    n = int(seconds / cfg.sample_period_s)
    io_ns = np.zeros(n, dtype=np.int64)
    fresh = 0
    last_seq = -1
    faults: list[str] = []
    link_error = ""
    gc.collect()
    gc.freeze()
    clock.start()
    try:
        for k in range(n):
            t = clock.wait_next()
            io[0] = 0
            loop.tick(t)
            clock.end_compute()
            io_ns[k] = io[0]
            if k == 1:
                loop.post(Command(CommandKind.ENABLE))
            seq = loop.slots[0].sample.seq if loop.slots[0].sample is not None else -1
            if seq != last_seq:
                fresh += 1
                last_seq = seq
            if not loop.link_ok:
                link_error = loop.link_error
                n = max(1, k + 1)
                io_ns = io_ns[:n]
                break
    finally:
        gc.unfreeze()
        faults = [fault_message(s.fault_code, s.fault_a, s.fault_b, s.fault_detail) for s in loop.slots if s.fault_code]
        b.close()
    ct = clock.compute_time
    r = {
        "ticks": n, "seconds": seconds, "rt": rt.as_dict(),
        "compute_p50_us": ct.percentile(50) / 1e3, "compute_p99_us": ct.percentile(99) / 1e3,
        "compute_p999_us": ct.percentile(99.9) / 1e3, "compute_max_us": ct.max_ns / 1e3,
        "backend_io_p50_us": float(np.percentile(io_ns, 50)) / 1e3,
        "backend_io_p99_us": float(np.percentile(io_ns, 99)) / 1e3,
        "wake_p99_us": clock.wake_latency.percentile(99) / 1e3, "overruns": clock.overruns,
        "skipped_deadlines": clock.skipped_deadlines, "fresh_position_fraction": fresh / n,
        "counters": dict(b.counters), "faults": faults, "link_error": link_error,
    }
    if not opts.as_json:
        print(f"can backend, 2 axes, real time over socketcand (emulator process), {n} ticks: "
              f"compute per tick p50 {r['compute_p50_us']:.0f} us, p99 {r['compute_p99_us']:.0f} us, "
              f"p99.9 {r['compute_p999_us']:.0f} us; backend read+write p50 {r['backend_io_p50_us']:.0f} us, "
              f"p99 {r['backend_io_p99_us']:.0f} us; wake p99 {r['wake_p99_us']:.0f} us; overruns {r['overruns']}; "
              f"a new position sample at {100 * r['fresh_position_fraction']:.1f} % of ticks", flush=True)
        for f in faults:
            print(f"  fault latched: {f}")
        if link_error:
            print(f"  link lost: {link_error}")
    r["bus_load"] = _load_table(opts.as_json)
    return r


@benchmark("can-lockstep")
def can_lockstep(opts: BenchOptions, steps: int = 3000) -> dict:
    import hal
    from bench.emulator import lockstep_round_trip

    # the backend starts the emulator's CAN face for the run and stops it on close
    r = lockstep_round_trip(hal.open_backend("can", ["x", "y"], {"spawn": {"seed": 1}}, 1e-3), steps)
    if not opts.as_json:
        print(f"can lockstep round trip (SYNC -> its TPDOs), 2 axes, {steps} steps: p50 {r['p50_ms']:.3f} ms  "
              f"p99 {r['p99_ms']:.3f} ms  max {r['max_ms']:.3f} ms", flush=True)
    return r
