"""Read a recording back, MCAP or CSV, into per-axis arrays named by the ``channels`` table.

Both CSV styles read: the ring's (``tick``, ``t_s``, ``<axis>.<field>`` for every axis) and an
experiment's (``t_s`` then one axis's ``<axis>.<field>``): they are the same naming since the
table unified them.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from daemon.recording import channels as C


class RecordingError(ValueError):
    """Not a recording this reader knows; the message says why."""


@dataclass
class RecordingData:
    axes: dict[str, dict[str, np.ndarray]]   # axis -> field -> values (incl. "tick" when known, "t_s")
    events: list[dict] = field(default_factory=list)
    faults: list[dict] = field(default_factory=list)
    metadata: dict[str, str] = field(default_factory=dict)
    path: Path | None = None


def load(path: Path | str) -> RecordingData:
    path = Path(path)
    if not path.exists():
        raise RecordingError(f"{path}: no such file")
    if path.suffix.lower() == ".mcap":
        return load_mcap(path)
    if path.suffix.lower() == ".csv":
        return load_csv(path)
    raise RecordingError(f"{path}: expected a .mcap or .csv recording")


def load_csv(path: Path) -> RecordingData:
    with path.open(newline="") as f:
        header = next(csv.reader(f), None)
    if not header or "t_s" not in header:
        raise RecordingError(f"{path}: no 't_s' column in the header: not a hydrotrack recording")
    try:
        data = np.genfromtxt(path, delimiter=",", skip_header=1, dtype=float, ndmin=2)
    except ValueError as exc:
        raise RecordingError(f"{path}: {exc}") from None
    if data.size == 0:
        data = np.empty((0, len(header)))
    axes: dict[str, dict[str, np.ndarray]] = {}
    t = data[:, header.index("t_s")]
    tick = data[:, header.index("tick")] if "tick" in header else None
    for j, name in enumerate(header):
        axis, dot, fld = name.partition(".")
        if not dot:
            continue
        d = axes.setdefault(axis, {"t_s": t} | ({"tick": tick} if tick is not None else {}))
        d[fld] = data[:, j]
    if not axes:
        raise RecordingError(f"{path}: no '<axis>.<field>' columns")
    for d in axes.values():
        if "error_m" not in d and "desired_position_m" in d and "position_m" in d:
            d["error_m"] = d["desired_position_m"] - d["position_m"]
    return RecordingData(axes, path=path)


def load_mcap(path: Path) -> RecordingData:
    try:
        from mcap.reader import make_reader
    except ImportError as exc:
        raise RecordingError("reading MCAP needs the 'mcap' package: pip install 'hydrotrack[viz]'") from exc
    rows: dict[str, list[dict]] = {}
    events: list[dict] = []
    faults: list[dict] = []
    meta: dict[str, str] = {}
    try:
        with path.open("rb") as f:
            reader = make_reader(f)
            for _schema, channel, message in reader.iter_messages(log_time_order=False):
                topic = channel.topic
                if topic.startswith("/axis/"):
                    rows.setdefault(topic[len("/axis/"):], []).append(json.loads(message.data))
                elif topic == C.EVENTS_TOPIC:
                    events.append(json.loads(message.data))
                elif topic == C.FAULTS_TOPIC:
                    faults.append(json.loads(message.data))
            f.seek(0)
            for m in make_reader(f).iter_metadata():
                if m.name == "hydrotrack":
                    meta = dict(m.metadata)
    except Exception as exc:  # noqa: BLE001 - the mcap package raises several kinds for a bad file
        raise RecordingError(f"{path}: not a readable MCAP file: {exc}") from None
    axes = {}
    for axis, msgs in rows.items():
        msgs.sort(key=lambda m: m["tick"])
        keys = [k for k in msgs[0] if k != "state_name"]
        axes[axis] = {k: np.array([np.nan if m.get(k) is None else m[k] for m in msgs], dtype=float) for k in keys}
    if not axes:
        raise RecordingError(f"{path}: no /axis/<name> channel")
    return RecordingData(axes, events, faults, meta, path)


def mcap_summary(path: Path | str) -> dict:
    """What ``mcap info`` shows: profile, time range, and each channel's topic, schema, message count."""
    from mcap.reader import make_reader

    with Path(path).open("rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        s = reader.get_summary()
    if s is None or s.statistics is None:
        raise RecordingError(f"{path}: no summary section (the file was not closed properly)")
    st = s.statistics
    chans = []
    for cid, ch in sorted(s.channels.items()):
        schema = s.schemas.get(ch.schema_id)
        chans.append({"id": cid, "topic": ch.topic, "encoding": ch.message_encoding,
                      "schema": schema.name if schema else None, "schema_encoding": schema.encoding if schema else None,
                      "messages": st.channel_message_counts.get(cid, 0)})
    return {"profile": header.profile, "library": header.library, "messages": st.message_count,
            "start_ns": st.message_start_time, "end_ns": st.message_end_time,
            "duration_s": (st.message_end_time - st.message_start_time) * 1e-9, "chunks": st.chunk_count,
            "channels": chans}


def format_summary(path: Path | str, s: dict) -> str:
    from daemon.timing.anchor import iso_utc

    lines = [f"{path}: MCAP, profile {s['profile']!r}, library {s['library']!r}",
             f"  messages {s['messages']}, chunks {s['chunks']}, duration {s['duration_s']:.3f} s "
             f"({iso_utc(s['start_ns'])} .. {iso_utc(s['end_ns'])})", "  channels:"]
    for c in s["channels"]:
        lines.append(f"    ({c['id']}) {c['topic']:<12s} {c['messages']:>9d} msgs  {c['encoding']} / "
                     f"{c['schema']} [{c['schema_encoding']}]")
    return "\n".join(lines)
