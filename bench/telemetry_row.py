"""``python -m bench telemetry-row``: cost of the tick's telemetry row (``ControlLoop._record``).

The row is written by field name through the ring's pin table (daemon/runtime/telemetry.py); this
measures what that costs per row on a running two-axis loop (the in-process plant, lockstep), so a
change to the table or the writer can be compared with the figure before it. Seven repeats of
200 000 rows each; the minimum is the figure least disturbed by other load.
"""

from __future__ import annotations

import statistics
import timeit

from bench import BenchOptions, benchmark


def run(rows: int = 200_000, repeats: int = 7) -> dict[str, float]:
    from bench._loop import enabled_plant_loop
    from daemon.config import load_config

    cfg = load_config()
    with enabled_plant_loop(cfg) as (loop, clock):
        for _ in range(49):  # 52 ticks in all before the row is timed
            loop.tick(clock.wait_next())
        record = loop._record
        per_row_ns = [timeit.timeit(lambda: record(0.5), number=rows) / rows * 1e9 for _ in range(repeats)]
    return {"axes": len(cfg.axes), "rows": rows, "repeats": repeats, "min_ns_per_row": min(per_row_ns),
            "median_ns_per_row": statistics.median(per_row_ns)}


@benchmark("telemetry-row")
def telemetry_row(opts: BenchOptions) -> dict:
    r = run()
    if not opts.as_json:
        print(f"telemetry row ({r['axes']} axes, {r['rows']} rows x {r['repeats']}): "
              f"min {r['min_ns_per_row']:.0f} ns, median {r['median_ns_per_row']:.0f} ns per row", flush=True)
    return r
