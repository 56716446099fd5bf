"""What recording costs off the tick, per telemetry row (both axes): the MCAP writer (JSON message
per axis per row, LZ4 chunks) against the CSV recorder's formatting, and the viz's Foxglove
encoding. These run in the recorder / viz threads, never in the tick, but inside the daemon
process (``run --record``) they share the GIL with it, so their cost per second matters.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from bench import BenchOptions, benchmark


@benchmark("recording")
def recording(opts: BenchOptions) -> dict:
    from daemon.recording import channels as C
    from daemon.recording.mcap_out import McapSink
    from daemon.runtime.telemetry import axis_column, columns

    axes = ("x", "y")
    n = 20_000
    rng = np.random.default_rng(1)
    rows = rng.normal(size=(n, len(columns(axes))))
    rows[:, 0] = np.arange(n)
    rows[:, 1] = np.arange(n) * 1e-3
    for i in range(len(axes)):
        rows[:, axis_column(i, "state")] = 2.0
    out: dict = {"rows": n}
    with tempfile.TemporaryDirectory() as d:
        sink = McapSink(Path(d) / "b.mcap", axes)
        t0 = time.perf_counter()
        for k in range(0, n, 50):  # the recorder's 50 ms chunks at 1 kHz
            sink.write_ring_rows(rows[k:k + 50], k)
        sink.close()
        out["mcap_us_per_row"] = (time.perf_counter() - t0) / n * 1e6
        out["mcap_bytes_per_row"] = (Path(d) / "b.mcap").stat().st_size / n
        fmt = ["%d" if c == "tick" or c.endswith(".state") else "%.9g" for c in columns(axes)]
        with (Path(d) / "b.csv").open("w") as f:
            t0 = time.perf_counter()
            for k in range(0, n, 20):
                np.savetxt(f, rows[k:k + 20], fmt=fmt, delimiter=",")
            out["csv_us_per_row"] = (time.perf_counter() - t0) / n * 1e6
        out["csv_bytes_per_row"] = (Path(d) / "b.csv").stat().st_size / n
    enc = C.AxisMessages()
    vals = rows[:, 2:2 + len(C.AXIS_FIELDS)]
    t0 = time.perf_counter()
    enc.encode_block(rows[:, 0].astype(np.int64), rows[:, 1], vals, 0)
    out["axis_json_us_per_row_per_axis"] = (time.perf_counter() - t0) / n * 1e6
    out["mcap_core_percent_at_1kHz"] = out["mcap_us_per_row"] * 1000 / 1e6 * 100
    if not opts.as_json:
        print(f"recording, {n} rows of 2 axes: MCAP {out['mcap_us_per_row']:.1f} us/row "
              f"({out['mcap_bytes_per_row']:.0f} B/row, {out['mcap_core_percent_at_1kHz']:.1f} % of a core at 1 kHz), "
              f"CSV {out['csv_us_per_row']:.1f} us/row ({out['csv_bytes_per_row']:.0f} B/row); "
              f"one AxisSample JSON {out['axis_json_us_per_row_per_axis']:.1f} us", flush=True)
    return out
