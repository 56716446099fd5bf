"""JSON shapes of what the daemon publishes: events, the decimated telemetry, and JSON encoding.

Every JSON the daemon sends is UTF-8, one object per message, ``allow_nan=False``: a non-finite
float becomes null (JSON has no NaN) rather than an invalid document.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from typing import Any

from daemon.runtime.api import Event
from daemon.runtime.telemetry import AXIS_FIELDS

try:  # state names for people; the wire keeps the number too
    from daemon.runtime.states import STATE_NAMES
except ImportError:  # pragma: no cover - the runtime always has them
    STATE_NAMES = ()


def _clean(v: Any) -> Any:
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, Mapping):
        return {str(k): _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    return v


def dumps(obj: Any) -> bytes:
    try:
        return json.dumps(obj, allow_nan=False, separators=(",", ":")).encode()
    except ValueError:  # a NaN/inf somewhere: replace them
        return json.dumps(_clean(obj), allow_nan=False, separators=(",", ":"), default=str).encode()
    except TypeError:   # something not JSON-serialisable from the runtime: say what it was
        return json.dumps(_clean(obj), allow_nan=False, separators=(",", ":"), default=str).encode()


def utc_ns_of(t_s: float, anchor) -> int | None:
    """UTC (ns) of loop time ``t_s`` by the loop's anchor; None without one or in simulated time."""
    if anchor is None or anchor.simulated:
        return None
    return anchor.utc_ns_at(t_s)


def event_json(ev: Event, seq: int, source: str = "runtime", anchor=None) -> dict[str, Any]:
    """``t_utc_ns``: the event's loop time placed in UTC by the loop's anchor (``daemon.timing.anchor``),
    null in simulated time; ``loop_start_utc_ns`` names the anchor, so two runs never mix."""
    return {"seq": seq, "kind": ev.kind, "t_s": ev.t_s, "t_utc_ns": utc_ns_of(ev.t_s, anchor),
            "loop_start_utc_ns": None if anchor is None else anchor.utc_ns,
            "target_id": ev.target_id, "axis": ev.axis, "source": source, "data": ev.data}


def state_name(value: float) -> str:
    i = int(value)
    return STATE_NAMES[i] if 0 <= i < len(STATE_NAMES) and i == value else str(value)


def telemetry_json(row: Sequence[float], axes: Sequence[str], anchor=None) -> dict[str, Any]:
    """One ring row as the decimated HMI message (``t_utc_ns`` as in ``event_json``)."""
    n = len(AXIS_FIELDS)
    out: dict[str, Any] = {"tick": int(row[0]), "t_s": float(row[1]), "t_utc_ns": utc_ns_of(float(row[1]), anchor),
                           "axes": {}}
    for i, axis in enumerate(axes):
        base = 2 + i * n
        values = {f: float(row[base + j]) for j, f in enumerate(AXIS_FIELDS)}
        state = int(values["state"])
        out["axes"][axis] = {**values, "state": state, "state_name": state_name(state)}
    return out
