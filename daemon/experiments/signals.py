"""A preallocated, named, unit-carrying record of every signal of an experiment (numpy, filled in place).

Like ``record.Recording`` but with the columns the experiment declares (the commissioning runs record
signals the tracking comparison does not: open-loop current, off-line estimates, a second observer).
CSV columns are named by ``daemon.recording.channels`` (``x.p_head_Pa``, ``x.velocity_m_per_s``), as
every recording's; an MCAP file with the same record is written beside each CSV.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np


def column_header(name: str, unit: str) -> str:
    u = unit.replace("/", "_per_").replace("^2", "2")
    return f"{name}_{u}" if u and u != "1" else name


class Signals:
    def __init__(self, columns: Mapping[str, str], n: int) -> None:
        self.units = dict(columns)
        self.n = 0
        self.capacity = n
        self.data = {name: np.full(n, np.nan) for name in self.units}

    def row(self) -> int:
        """Start a new row; returns its index (fill with ``self.data[name][i] = value``)."""
        i = self.n
        if i >= self.capacity:
            raise IndexError(f"signal record full ({self.capacity} rows)")
        self.n = i + 1
        return i

    def __getitem__(self, name: str) -> np.ndarray:
        return self.data[name][: self.n]

    def __contains__(self, name: str) -> bool:
        return name in self.data

    def add_column(self, name: str, unit: str, values: np.ndarray) -> None:
        """Append a derived (off-line) column of the same length as the record."""
        values = np.asarray(values, dtype=float)
        if values.shape != (self.n,):
            raise ValueError(f"column {name!r} has {values.shape} values, the record {self.n} rows")
        self.units[name] = unit
        col = np.full(self.capacity, np.nan)
        col[: self.n] = values
        self.data[name] = col

    def has_values(self, name: str) -> bool:
        """True when the column exists and holds finite values (ground truth is NaN on hardware)."""
        return name in self.data and self.n > 0 and bool(np.all(np.isfinite(self[name])))

    def write_csv(self, path: Path, axis: str = "x") -> list[Path]:
        """The CSV (``tick``, ``t_s``, ``<axis>.<field>``: the names of ``daemon.recording.channels``,
        a column it does not name keeps ``name_unit``) and the same record as MCAP beside it."""
        from daemon.recording.tables import write_axis_recording

        return write_axis_recording(path, axis, self.units, {c: self[c] for c in self.units})
