"""An experiment's per-tick record of one axis, written as CSV and as MCAP beside it, both named by
the ``channels`` table (``x_d`` -> ``desired_position_m``, ...). One function for both experiment
record types (``experiments.record.Recording`` and ``experiments.signals.Signals``)."""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from daemon.recording import channels as C
from daemon.runtime.recorder import CsvWriter


def fields_of(units: Mapping[str, str]) -> dict[str, str]:
    """short column name -> channel field, ``t`` excluded."""
    return {name: C.field_of(name, unit) for name, unit in units.items() if name != "t"}


def _ticks(t: np.ndarray) -> np.ndarray:
    if len(t) < 2 or not np.isfinite(t[1] - t[0]) or t[1] <= t[0]:
        return np.arange(len(t))
    return np.rint(t / (t[1] - t[0])).astype(np.int64)


def write_axis_csv(path: Path, axis: str, units: Mapping[str, str], data: Mapping[str, np.ndarray]) -> Path:
    """``tick``, ``t_s``, then ``<axis>.<field>`` for every column, in the project's one CSV format
    (``daemon.runtime.recorder.CsvWriter``)."""
    names = [n for n in units if n != "t"]
    fields = fields_of(units)
    t = np.asarray(data["t"], dtype=float)
    ticks = _ticks(t)
    rows = np.column_stack([ticks, t, *(np.asarray(data[n], dtype=float) for n in names)])
    with path.open("w") as f:
        CsvWriter(f, ["tick", "t_s", *(C.csv_column(axis, fields[n]) for n in names)]).write(rows)
    return path


def write_axis_mcap(path: Path, axis: str, units: Mapping[str, str], data: Mapping[str, np.ndarray],
                    metadata: Mapping[str, str] | None = None) -> Path | None:
    """The same record as MCAP (``/axis/<axis>``, ``AxisSample`` schema); None when the ``mcap``
    package is missing (said once on stderr: the CSV is still there)."""
    try:
        from daemon.recording.mcap_out import McapSink

        sink = McapSink(path, (axis,))
    except RuntimeError as exc:
        print(f"note: {path.name} not written: {exc}", file=sys.stderr)
        return None
    names = [n for n in units if n != "t"]
    fields = fields_of(units)
    t = np.asarray(data["t"], dtype=float)
    ticks = _ticks(t)
    ch = sink.axis_channel[axis]
    cols = [np.asarray(data[n], dtype=float).tolist() for n in names]
    keys = [fields[n] for n in names]
    has_err = "desired_position_m" in keys and "position_m" in keys
    # MCAP time is unsigned: a record whose time starts before 0 (a lead-in) is shifted to start at 0
    finite = t[np.isfinite(t)]
    shift_s = -min(0.0, float(finite.min())) if finite.size else 0.0
    for i, (k, tt) in enumerate(zip(ticks.tolist(), t.tolist(), strict=True)):
        msg: dict = {"tick": k, "row": i, "t_s": tt}
        for key, col in zip(keys, cols, strict=True):
            v = col[i]
            msg[key] = v if math.isfinite(v) else None
        if has_err and msg["desired_position_m"] is not None and msg["position_m"] is not None:
            msg["error_m"] = msg["desired_position_m"] - msg["position_m"]
        t_ns = round((tt + shift_s) * 1e9) if math.isfinite(tt) else 0
        sink.add_message(ch, t_ns, json.dumps(msg, separators=(",", ":")).encode())
    sink.counts[C.axis_topic(axis)] = len(t)
    sink.close({"source": "experiment", "time_base_note": "simulated loop time from 0 (no wall-clock anchor)",
                **(metadata or {})})
    return path


def write_axis_recording(csv_path: Path, axis: str, units: Mapping[str, str], data: Mapping[str, np.ndarray],
                         metadata: Mapping[str, str] | None = None) -> list[Path]:
    """CSV at ``csv_path`` and MCAP beside it (same stem): the paths written."""
    out = [write_axis_csv(csv_path, axis, units, data)]
    m = write_axis_mcap(csv_path.with_suffix(".mcap"), axis, units, data, metadata)
    if m is not None:
        out.append(m)
    return out
