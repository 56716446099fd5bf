"""Binary telemetry batches: one axis, consecutive rows of the ``TelemetryRing``, versioned.

Published on ``hydrotrack/<machine>/telemetry/bin/<axis>``. Little-endian, no padding; a 64-byte
header then ``row_count`` rows of ``field_count`` float32, row-major::

    off size type  field
    0   4    4s    magic        b"HTTM"
    4   1    u8    version      2 (a decoder rejects any other; 1 had no anchor, a 48-byte header)
    5   1    u8    value_size   4: float32 values (the only one defined in version 2)
    6   1    u8    axis_index   the axis's position in the daemon config's axis order
    7   1    u8    axis_count   how many axes the daemon has
    8   4    u32   stream_id    random per publisher start: a change means seq and first_row restarted
    12  4    u32   seq          +1 per batch of this axis (wraps at 2**32): a gap is a batch lost on the way
    16  8    u64   first_row    ring row number of the first row (rows the loop committed since it
                                started); consecutive batches continue it: first_row + row_count
    24  8    u64   first_tick   loop deadline index k of the first row
    32  8    f64   t0_s         t_s of the first row (seconds since the loop started)
    40  2    u16   row_count    1..MAX_ROWS
    42  2    u16   field_count  columns per row, FIELDS below (18; 13 before the observer's pins were appended)
    44  4    u32   lost_rows    rows the publisher lost to ring overrun just before this batch (its
                                first_row then jumps by as much): lost at the source, not on the wire
    48  8    i64   loop_start_utc_ns   UTC (ns since the epoch) of loop time 0, 0 if unknown
                                (``daemon.timing.anchor``): UTC of a row = this + t_s * 1e9
    56  8    i64   loop_start_mono_ns  CLOCK_MONOTONIC (ns) of loop time 0; 0 when loop time is
                                simulated (lockstep) or unknown
    64  ...  f32   rows

Columns (``FIELDS``): ``tick_offset`` (tick - first_tick; exact in float32 below 2**24),
``dt_s`` (t_s - t0_s), then the ring's per-axis fields in ``AXIS_FIELDS`` order (SI units,
``state`` the AxisState value). The anchor is the same in every batch of one run (the loop takes it
once at start): it costs 16 bytes a batch and lets any single batch be placed in UTC. A decoder must
use ``field_count`` from the header and ignore columns past the ones it knows (a later version may
append some).

Why float32: it halves the stream (2 axes x 1 kHz x 18 x 4 B = 144 kB/s instead of 288 kB/s) and
loses nothing the machine can measure. Float32 has a 24-bit significand, a relative step of
6e-8: 0.02 um at 0.3 m (the sensor's quantum is 25 um), 2 Pa at 20 MPa (the 12-bit ADC's step is
kPa), 4 nA at 50 mA (the valve wire's step is 1 uA), 0.001 N at 10 kN. Time is where float32 would
fail (at one day of uptime its step is 8 ms), so absolute time and tick are in the header as f64
and u64 and the rows carry only small offsets from them.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from daemon.runtime.telemetry import AXIS_FIELDS

MAGIC = b"HTTM"
VERSION = 2
VALUE_SIZE = 4
HEADER = struct.Struct("<4sBBBBIIQQdHHIqq")
HEADER_SIZE = HEADER.size  # 64
FIELDS = ("tick_offset", "dt_s", *AXIS_FIELDS)
MAX_ROWS = 4096  # keeps dt_s exact to ~0.2 us and tick_offset exact

assert HEADER_SIZE == 64


class TelemetryDecodeError(ValueError):
    """A batch that is not a valid version-2 telemetry batch; the message says why."""


@dataclass(frozen=True, slots=True)
class TelemetryBatch:
    axis_index: int
    axis_count: int
    stream_id: int
    seq: int
    first_row: int
    first_tick: int
    t0_s: float
    lost_rows: int
    rows: np.ndarray  # float32 [row_count, field_count]
    loop_start_utc_ns: int = 0   # 0: unknown
    loop_start_mono_ns: int = 0  # 0: simulated time or unknown

    @property
    def row_count(self) -> int:
        return int(self.rows.shape[0])

    @property
    def ticks(self) -> np.ndarray:
        return self.first_tick + self.rows[:, 0].astype(np.int64)

    @property
    def t_s(self) -> np.ndarray:
        return self.t0_s + self.rows[:, 1].astype(np.float64)

    def column(self, name: str) -> np.ndarray:
        return self.rows[:, FIELDS.index(name)]


def encode_batch(axis_index: int, axis_count: int, stream_id: int, seq: int, first_row: int,
                 ticks: np.ndarray, t_s: np.ndarray, values: np.ndarray, lost_rows: int = 0,
                 loop_start_utc_ns: int = 0, loop_start_mono_ns: int = 0) -> bytes:
    """``values`` [n, len(AXIS_FIELDS)] (any float dtype), ``ticks`` and ``t_s`` [n]; the anchor
    from ``TelemetryRing.anchor`` (0, 0 when there is none)."""
    n = int(values.shape[0])
    if not 1 <= n <= MAX_ROWS:
        raise ValueError(f"a batch holds 1..{MAX_ROWS} rows, got {n}")
    if values.shape[1] != len(AXIS_FIELDS):
        raise ValueError(f"expected {len(AXIS_FIELDS)} axis fields, got {values.shape[1]}")
    first_tick = int(ticks[0])
    t0 = float(t_s[0])
    out = np.empty((n, len(FIELDS)), dtype="<f4")
    out[:, 0] = ticks - first_tick
    out[:, 1] = t_s - t0
    out[:, 2:] = values
    head = HEADER.pack(MAGIC, VERSION, VALUE_SIZE, axis_index, axis_count, stream_id & 0xFFFFFFFF,
                       seq & 0xFFFFFFFF, first_row, first_tick, t0, n, len(FIELDS), min(lost_rows, 0xFFFFFFFF),
                       loop_start_utc_ns, loop_start_mono_ns)
    return head + out.tobytes()


def decode_batch(data: bytes | bytearray | memoryview) -> TelemetryBatch:
    if len(data) < HEADER_SIZE:
        raise TelemetryDecodeError(f"batch is {len(data)} bytes, shorter than the {HEADER_SIZE}-byte header")
    (magic, version, value_size, axis_index, axis_count, stream_id, seq, first_row, first_tick, t0,
     n, nf, lost, utc_ns, mono_ns) = HEADER.unpack_from(data, 0)
    if magic != MAGIC:
        raise TelemetryDecodeError(f"bad magic {magic!r} (expected {MAGIC!r})")
    if version != VERSION:
        raise TelemetryDecodeError(f"telemetry version {version} is not supported (this decoder reads {VERSION})")
    if value_size != VALUE_SIZE:
        raise TelemetryDecodeError(f"value size {value_size} is not supported (version 2 is float32)")
    if nf < len(FIELDS):
        raise TelemetryDecodeError(f"batch has {nf} fields per row, fewer than the {len(FIELDS)} of version 2")
    expected = HEADER_SIZE + n * nf * VALUE_SIZE
    if len(data) != expected:
        raise TelemetryDecodeError(f"batch is {len(data)} bytes, header says {expected} ({n} rows x {nf} fields)")
    rows = np.frombuffer(data, dtype="<f4", count=n * nf, offset=HEADER_SIZE).reshape(n, nf)[:, :len(FIELDS)]
    return TelemetryBatch(axis_index, axis_count, stream_id, seq, first_row, first_tick, t0, lost, rows,
                          utc_ns, mono_ns)


def schema(axes: Sequence[str], period_s: float) -> dict:
    """The layout as JSON, answered on ``telemetry/schema``."""
    return {"version": VERSION, "magic": MAGIC.decode(), "byte_order": "little", "value_type": "float32",
            "header_struct": HEADER.format, "header_size": HEADER_SIZE,
            "header_fields": ["magic", "version", "value_size", "axis_index", "axis_count", "stream_id", "seq",
                              "first_row", "first_tick", "t0_s", "row_count", "field_count", "lost_rows",
                              "loop_start_utc_ns", "loop_start_mono_ns"],
            "fields": list(FIELDS), "axes": list(axes), "sample_period_s": period_s}


class GapTracker:
    """Per-axis completeness on the subscriber side: batches lost on the wire (seq gaps) and rows
    missing between batches (first_row gaps, which include the publisher's ``lost_rows``)."""

    def __init__(self) -> None:
        self.stream_id: int | None = None
        self.next_seq: int | None = None
        self.next_row: int | None = None
        self.batches = 0
        self.rows = 0
        self.seq_gaps = 0          # batches missing
        self.missing_rows = 0      # rows missing (any cause)
        self.source_lost_rows = 0  # of which the publisher reported as lost at the ring
        self.restarts = 0

    def add(self, b: TelemetryBatch) -> None:
        if self.stream_id is not None and b.stream_id != self.stream_id:
            self.restarts += 1
            self.next_seq = self.next_row = None
        self.stream_id = b.stream_id
        if self.next_seq is not None:
            self.seq_gaps += (b.seq - self.next_seq) & 0xFFFFFFFF
        if self.next_row is not None and b.first_row > self.next_row:
            self.missing_rows += b.first_row - self.next_row
        self.source_lost_rows += b.lost_rows
        self.next_seq = (b.seq + 1) & 0xFFFFFFFF
        self.next_row = b.first_row + b.row_count
        self.batches += 1
        self.rows += b.row_count

    def as_dict(self) -> dict:
        return {"batches": self.batches, "rows": self.rows, "seq_gaps": self.seq_gaps,
                "missing_rows": self.missing_rows, "source_lost_rows": self.source_lost_rows,
                "restarts": self.restarts}
