"""Binary telemetry: the layout round-trips, bad batches are refused with a reason, and a 1 kHz
stream reaches a subscriber over Zenoh complete (sequence- and row-checked) with the right
values; the decimated JSON stream runs at about its rate."""

from __future__ import annotations

import json
import struct
import threading
import time

import numpy as np
import pytest

from daemon.net import telemetry_codec as C
from daemon.net.service import ZenohService
from daemon.net.telemetry_codec import GapTracker, TelemetryDecodeError, decode_batch, encode_batch
from daemon.runtime.telemetry import AXIS_FIELDS
from tests.support.net_support import FakeHandle, RingWriter, client, make_cfg, row_value, wait_until

pytestmark = pytest.mark.timeout(60)
NF = len(AXIS_FIELDS)


def _batch(n=5, first_tick=1_000_000_000_123, t0=86_400.25, seq=7, first_row=42, lost=3):
    ticks = first_tick + np.arange(n)
    t_s = t0 + np.arange(n) * 0.001
    values = np.arange(n * NF, dtype=float).reshape(n, NF) * 0.001 + 0.1
    return encode_batch(1, 2, 0xDEADBEEF, seq, first_row, ticks, t_s, values, lost), ticks, t_s, values


def test_header_is_64_bytes_and_fields_are_documented_order():
    assert C.HEADER_SIZE == 64 and C.VERSION == 2
    assert C.FIELDS[:2] == ("tick_offset", "dt_s") and C.FIELDS[2:] == AXIS_FIELDS


def test_round_trip_keeps_time_exact_and_values_to_float32():
    data, ticks, t_s, values = _batch()
    assert len(data) == 64 + 5 * len(C.FIELDS) * 4
    b = decode_batch(data)
    assert (b.axis_index, b.axis_count, b.stream_id, b.seq, b.first_row, b.lost_rows) == (1, 2, 0xDEADBEEF, 7, 42, 3)
    assert b.row_count == 5 and b.first_tick == int(ticks[0])
    assert np.array_equal(b.ticks, ticks)  # a day of uptime and beyond: still exact
    assert np.max(np.abs(b.t_s - t_s)) < 1e-9
    got = b.rows[:, 2:].astype(float)
    assert np.max(np.abs(got - values) / np.abs(values)) < 1e-7  # float32's relative step
    assert b.column("state")[0] == np.float32(values[0, AXIS_FIELDS.index("state")])


def test_anchor_rides_in_the_header_and_places_rows_in_utc():
    """Version 2: the loop's wall-clock anchor (UTC and CLOCK_MONOTONIC of loop time 0) in every batch."""
    n = 3
    utc0, mono0 = 1_797_400_000_123_456_789, 5_000_000_000_000
    b = decode_batch(encode_batch(0, 1, 1, 0, 0, np.arange(n), 10.0 + np.arange(n) * 0.001, np.zeros((n, NF)), 0,
                                  utc0, mono0))
    assert (b.loop_start_utc_ns, b.loop_start_mono_ns) == (utc0, mono0)
    # UTC of the second row: anchor + t_s, to the nanosecond (t_s is f64 in the header, dt_s f32 small)
    assert abs(b.loop_start_utc_ns + round(float(b.t_s[1]) * 1e9) - (utc0 + 10_001_000_000)) < 1000


def test_position_resolution_survives_float32():
    # 25 um sensor quantum at the far end of a 0.3 m stroke: float32 keeps it to ~0.03 um
    pos = np.array([0.299975, 0.3])
    vals = np.zeros((2, NF))
    vals[:, AXIS_FIELDS.index("position_m")] = pos
    b = decode_batch(encode_batch(0, 1, 1, 0, 0, np.array([1, 2]), np.array([0.001, 0.002]), vals))
    assert np.max(np.abs(b.column("position_m") - pos)) < 5e-8


@pytest.mark.parametrize("mutate, words", [
    (lambda d: d[:20], "shorter than the 64-byte header"),
    (lambda d: b"XXXX" + d[4:], "bad magic"),
    (lambda d: d[:4] + bytes([1]) + d[5:], "version 1 is not supported"),
    (lambda d: d[:4] + bytes([3]) + d[5:], "version 3 is not supported"),
    (lambda d: d[:5] + bytes([8]) + d[6:], "value size 8"),
    (lambda d: d[:-4], "header says"),
    (lambda d: d[:42] + struct.pack("<H", 3) + d[44:], f"fewer than the {len(C.FIELDS)}"),
])
def test_bad_batches_are_refused_with_a_reason(mutate, words):
    data, *_ = _batch()
    with pytest.raises(TelemetryDecodeError, match=words):
        decode_batch(mutate(data))


def test_decoder_ignores_columns_a_later_version_appends():
    data, *_ = _batch(n=2)
    head = bytearray(data[:C.HEADER_SIZE])
    rows = np.frombuffer(data[C.HEADER_SIZE:], dtype="<f4").reshape(2, len(C.FIELDS))
    wider = np.hstack([rows, np.full((2, 1), 9.0, dtype="<f4")])
    struct.pack_into("<H", head, 42, len(C.FIELDS) + 1)
    b = decode_batch(bytes(head) + wider.tobytes())
    assert b.rows.shape == (2, len(C.FIELDS)) and np.array_equal(b.rows, rows)


def test_encode_refuses_empty_and_oversized_batches():
    with pytest.raises(ValueError):
        encode_batch(0, 1, 0, 0, 0, np.array([]), np.array([]), np.zeros((0, NF)))
    n = C.MAX_ROWS + 1
    with pytest.raises(ValueError):
        encode_batch(0, 1, 0, 0, 0, np.arange(n), np.zeros(n), np.zeros((n, NF)))


def test_gap_tracker_tells_wire_loss_from_source_loss():
    def b(seq, first_row, n=5, lost=0, stream=1):
        return decode_batch(encode_batch(0, 1, stream, seq, first_row, np.arange(n) + first_row,
                                         np.zeros(n), np.zeros((n, NF)), lost))

    g = GapTracker()
    for x in (b(0, 0), b(1, 5), b(3, 15), b(4, 30, lost=10)):  # seq 2 lost on the wire; 10 rows lost at the ring
        g.add(x)
    assert g.seq_gaps == 1 and g.missing_rows == 5 + 10 and g.source_lost_rows == 10 and g.rows == 20
    g.add(b(0, 0, stream=2))  # publisher restarted
    assert g.restarts == 1 and g.seq_gaps == 1


def test_stream_over_zenoh_is_complete_at_1khz():
    """~3 s of 1 kHz rows from a writer thread reach a remote subscriber, none missing, values intact."""
    h = FakeHandle()
    cfg = make_cfg()
    batches: dict[str, list] = {"x": [], "y": []}
    json_msgs: list[dict] = []
    lock = threading.Lock()
    with ZenohService(h, cfg) as svc, client(cfg) as c:
        def on_bin(sample):
            with lock:
                batches[str(sample.key_expr).rsplit("/", 1)[-1]].append(decode_batch(sample.payload.to_bytes()))

        sub = c.declare_subscriber(svc.keys.telemetry_bin_all, on_bin)
        jsub = c.declare_subscriber(svc.keys.telemetry_json,
                                    lambda s: json_msgs.append(json.loads(s.payload.to_bytes())))
        schema = [json.loads(r.ok.payload.to_bytes()) for r in c.get(svc.keys.telemetry_schema, timeout=3.0) if r.ok]
        time.sleep(0.3)  # the subscriptions reach the daemon before the first row
        w = RingWriter(h.telemetry, seconds=3.0)
        w.start()
        w.join(10.0)
        assert wait_until(lambda: sum(b.row_count for b in batches["y"]) >= w.rows, 5.0)
        sub.undeclare()
        jsub.undeclare()
    n = w.rows
    assert n >= 2900
    assert schema and schema[0]["fields"] == list(C.FIELDS) and schema[0]["axes"] == ["x", "y"]
    for ai, axis in enumerate(("x", "y")):
        g = GapTracker()
        for b in batches[axis]:
            g.add(b)
            assert b.axis_index == ai and b.axis_count == 2
        assert g.seq_gaps == 0 and g.missing_rows == 0 and g.source_lost_rows == 0, g.as_dict()
        assert g.rows == n
        ticks = np.concatenate([b.ticks for b in batches[axis]])
        assert np.array_equal(ticks, np.arange(1, n + 1))
        vals = np.concatenate([b.rows[:, 2:] for b in batches[axis]]).astype(float)
        st = AXIS_FIELDS.index("state")
        others = [j for j in range(NF) if j != st]
        expect = np.array([[row_value(k, ai, j) for j in others] for k in ticks])
        assert np.max(np.abs(vals[:, others] - expect)) < 1e-6
        assert set(vals[:, st]) == {2.0}
        # batched every few ms: a handful of rows each, not one message per row
        assert 2.0 <= g.rows / g.batches <= 20.0
    # the decimated JSON stream: ~50 Hz over ~3 s, newest rows, state by name
    assert 100 <= len(json_msgs) <= 200, len(json_msgs)
    last = json_msgs[-1]
    assert set(last["axes"]) == {"x", "y"} and last["axes"]["x"]["state_name"] == "ENABLED"
    assert last["axes"]["y"]["position_m"] == pytest.approx(row_value(last["tick"], 1, 1))


def test_ring_overrun_is_reported_as_lost_rows():
    """If the publisher falls a whole ring behind, the next batch says how many rows were lost."""
    h = FakeHandle(ring_rows=64)
    cfg = make_cfg(zenoh_cfg={"telemetry_batch_s": 0.1})
    got: list = []
    with ZenohService(h, cfg) as svc, client(cfg) as c:
        sub = c.declare_subscriber(svc.keys.telemetry_bin("x"),
                                   lambda s: got.append(decode_batch(s.payload.to_bytes())))
        time.sleep(0.3)
        w = RingWriter(h.telemetry, seconds=0)
        for k in range(1, 201):  # 200 rows at once into a 64-row ring, before the publisher's next run
            w.write_row(k)
        assert wait_until(lambda: sum(b.row_count for b in got) > 0, 3.0)
        time.sleep(0.2)
        sub.undeclare()
    g = GapTracker()
    for b in got:
        g.add(b)
    assert g.source_lost_rows > 0 and g.rows + g.source_lost_rows == 200, g.as_dict()
    assert got[-1].first_row + got[-1].row_count == 200
