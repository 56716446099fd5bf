"""Lockstep round trip through the emulator process over loopback UDP (two axes).

One step = ``write()`` of both valve commands + the emulator advancing 1 ms + ``read()`` of the
reply frame: the cost a lockstep HIL run pays per tick across the process boundary.
"""

from __future__ import annotations

import time

from bench import BenchOptions, benchmark


def lockstep_round_trip(b, steps: int) -> dict:
    """Time ``write()`` + ``read()`` of ``b`` (an open lockstep backend) ``steps`` times, close it."""
    import numpy as np

    from hal import ValveCommand

    cmds = [ValveCommand(a) for a in b.axes]
    rtt_ns = np.empty(steps, dtype=np.int64)
    try:
        for k in range(steps):
            t0 = time.perf_counter_ns()
            b.write(cmds)
            b.read()
            rtt_ns[k] = time.perf_counter_ns() - t0
    finally:
        b.close()
    return {"steps": steps, "p50_ms": float(np.percentile(rtt_ns, 50)) / 1e6,
            "p99_ms": float(np.percentile(rtt_ns, 99)) / 1e6, "max_ms": float(rtt_ns.max()) / 1e6}


@benchmark("emulator")
def emulator_round_trip(opts: BenchOptions, steps: int = 2000) -> dict:
    import hal

    # the backend starts its emulator process for the run and stops it on close
    r = lockstep_round_trip(hal.open_backend("emulator", ["x", "y"], {"spawn": {"seed": 1}}, 1e-3), steps)
    if not opts.as_json:
        print(f"emulator lockstep round trip, 2 axes, {steps} steps: p50 {r['p50_ms']:.3f} ms  "
              f"p99 {r['p99_ms']:.3f} ms  max {r['max_ms']:.3f} ms", flush=True)
    return r
