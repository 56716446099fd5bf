"""Run outputs of the commissioning experiments: the CSV, the PNGs and the summary JSON of one run.

Every commissioning experiment writes ``<experiment>_<axis>_summary.json`` (SI values, units in the
key names) next to its CSV and PNGs; ``commissioning.load_summary`` reads it back. Its own module
(below every experiment and ``commissioning``) so that an experiment writing its outputs and
``commissioning`` proposing from them need not import each other.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

if TYPE_CHECKING:
    import numpy as np

    from daemon.experiments.signals import Signals


class RecordedRun(Protocol):
    """What ``write_run_outputs`` needs of a run (``QuasistaticRun``, ``SinusoidRun``)."""

    @property
    def axis(self) -> str: ...

    @property
    def signals(self) -> Signals: ...


SUMMARY_SUFFIX = "_summary.json"


def summary_path(out: Path, experiment: str, axis: str) -> Path:
    return out / f"{experiment}_{axis}{SUMMARY_SUFFIX}"


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None  # JSON has no NaN; "not available" is null
    if hasattr(obj, "item") and callable(obj.item):  # numpy scalars
        return _jsonable(obj.item())
    if isinstance(obj, Path):
        return str(obj)
    return obj


def write_summary(summary: Mapping[str, object], out: Path, experiment: str, axis: str,
                  files: Sequence[Path] = ()) -> Path:
    p = summary_path(out, experiment, axis)
    data = dict(summary)
    data["files"] = [f.name for f in files] + [p.name]
    p.write_text(json.dumps(_jsonable(data), indent=2) + "\n")
    return p


def write_run_outputs(r: RecordedRun, summary: Mapping[str, object], out: Path, experiment: str,
                      derived: dict[str, np.ndarray], columns: Sequence[tuple[str, str, str]],
                      plot: Callable[..., list[Path]]) -> list[Path]:
    """One run's files in ``out``: ``<experiment>_<axis>.csv`` (the recorded signals, plus each off-line
    column ``(name, unit, key in derived)`` the record lacks), the PNGs ``plot(r, derived, summary,
    out)`` draws, and last the summary, which names them all. Returns the paths in that order."""
    out.mkdir(parents=True, exist_ok=True)
    sig = r.signals
    for name, unit, key in columns:
        if name not in sig:  # a second write of the same run keeps the columns the first one added
            sig.add_column(name, unit, derived[key])
    csv_path = out / f"{experiment}_{r.axis}.csv"
    paths = sig.write_csv(csv_path, r.axis) + plot(r, derived, summary, out)
    paths.append(write_summary(summary, out, experiment, r.axis, paths))
    return paths


def dumps(summary: Mapping[str, object]) -> str:
    return json.dumps(_jsonable(summary), indent=2)
