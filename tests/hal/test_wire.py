"""hal.wire: frames round-trip exactly, and anything malformed is a typed WireError, never a crash."""

import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hal import HalError, wire


def _sensor(n=2):
    w = wire.SensorWriter(n, epoch=0xDEADBEEF)
    for k in range(n):
        w.axis(k, -1234 + k, 4095 - k, 17 + k, wire.ST_POSITION_VALID | wire.ST_VALVE_FAILSAFE)
    return bytes(w.head(seq=0xFFFFFFFF, t_ns=123_456_789_012, cmd_echo=42, flags=wire.SF_LOCKSTEP))


def test_header_layout_is_the_documented_one():
    b = _sensor(2)
    assert b[:2] == b"HT" and b[2] == wire.WIRE_VERSION and b[3] == wire.SENSOR and b[4] == 2
    assert wire.WIRE_VERSION == 2  # 2: the session epoch (version 1 frames are refused)
    assert len(b) == 26 + 2 * 10 == wire.sensor_size(2)
    assert struct.unpack_from("<I", b, 6)[0] == 0xFFFFFFFF
    assert struct.unpack_from("<Q", b, 10)[0] == 123_456_789_012
    assert struct.unpack_from("<I", b, 18)[0] == 42
    assert struct.unpack_from("<I", b, 22)[0] == 0xDEADBEEF
    assert struct.unpack_from("<iHHH", b, 26) == (-1234, 4095, 17, wire.ST_POSITION_VALID | wire.ST_VALVE_FAILSAFE)
    assert wire.command_size(2) == 22 + 12 and wire.truth_size(2) == 18 + 128
    c = bytes(wire.CommandWriter(1, epoch=7).head(1, 2))
    assert struct.unpack_from("<I", c, 18)[0] == 7 and len(wire.pack_hello(1, 2, 2, 9)) == 22


def test_epochs_are_random_nonzero_u32_and_round_trip():
    epochs = {wire.new_epoch() for _ in range(50)}
    assert len(epochs) == 50 and all(0 < e <= wire.U32_MASK for e in epochs)
    assert wire.decode(_sensor(1)).epoch == 0xDEADBEEF
    assert wire.decode(bytes(wire.CommandWriter(1, epoch=5).head(1, 2))).epoch == 5
    assert wire.decode(wire.pack_hello(1, 2, 2, 9)).epoch == 9


def test_a_version_1_frame_is_refused_by_its_version():
    v1 = struct.pack("<HBBBBIQI", wire.MAGIC, 1, wire.SENSOR, 1, 0, 1, 2, 3) + bytes(10)  # old 22 + 10 layout
    with pytest.raises(wire.WireVersionError, match="wire version 1 .this end speaks 2"):
        wire.validate(v1)


def test_sensor_round_trip():
    f = wire.decode(_sensor(3))
    assert isinstance(f, wire.SensorFrame)
    assert (f.seq, f.t_ns, f.cmd_echo, f.flags, f.epoch) == (0xFFFFFFFF, 123_456_789_012, 42, wire.SF_LOCKSTEP,
                                                          0xDEADBEEF)
    assert [(a.position_counts, a.p_head_counts, a.p_rod_counts) for a in f.axes] == [
        (-1234, 4095, 17), (-1233, 4094, 18), (-1232, 4093, 19)]
    assert wire.Status(f.axes[0].status) == wire.Status.POSITION_VALID | wire.Status.VALVE_FAILSAFE


def test_command_round_trip_and_current_resolution():
    w = wire.CommandWriter(2)
    w.axis(0, 0.0123456, True)
    w.axis(1, -0.0357, False)
    f = wire.decode(bytes(w.head(7, 99, wire.CHF_LATCH_ONLY)))
    assert isinstance(f, wire.CommandFrame) and (f.seq, f.t_ns, f.flags) == (7, 99, wire.CHF_LATCH_ONLY)
    assert f.axes[0].current_uA == 12346 and f.axes[0].enable
    assert f.axes[1].current_A == pytest.approx(-0.0357, abs=1e-6) and not f.axes[1].enable


def test_writers_clip_to_the_field_ranges_and_reuse_their_buffer():
    w = wire.CommandWriter(1)
    buf_id = id(w.buf)
    w.axis(0, 1e6, True)  # 1 MA: clipped to i32
    assert wire.decode(bytes(w.head(1, 0))).axes[0].current_uA == 2**31 - 1
    s = wire.SensorWriter(1)
    s.axis(0, -(2**40), 0, 0, 0)
    assert wire.decode(bytes(s.head(1, 0, 0))).axes[0].position_counts == -(2**31)
    assert id(w.buf) == buf_id


def test_truth_hello_control_round_trip():
    t = wire.TruthWriter(2)
    t.axis(0, 0.1, 0.2, 0.3, 150.0, -0.5, 1e6, 2e6, 0.01)
    t.axis(1, *([1.5] * 8))
    f = wire.decode(bytes(t.head(5, 6)))
    assert isinstance(f, wire.TruthFrame) and f.seq == 5
    a = f.axes[0]
    assert (a.position_m, a.friction_N, a.spool, a.current_A) == (0.1, 150.0, -0.5, 0.01)
    h = wire.decode(wire.pack_hello(3, 4, 2))
    assert h == wire.HelloFrame(3, 4, 2, 0)
    c = wire.decode(wire.pack_control({"id": 1, "cmd": "fault", "kind": "spikes"}))
    assert isinstance(c, wire.ControlMessage) and not c.reply and c.body["kind"] == "spikes"
    assert wire.decode(wire.pack_control({"ok": True}, reply=True)).reply


@pytest.mark.parametrize("mutate, error", [
    (lambda b: b[:5], wire.WireTruncatedError),
    (lambda b: b[:-1], wire.WireTruncatedError),
    (lambda b: b + b"\0", wire.WireTruncatedError),
    (lambda b: b"XX" + b[2:], wire.WireMagicError),
    (lambda b: b[:2] + bytes([1]) + b[3:], wire.WireVersionError),
    (lambda b: b[:2] + bytes([3]) + b[3:], wire.WireVersionError),
    (lambda b: b[:3] + bytes([99]) + b[4:], wire.WireTypeError),
    (lambda b: b[:4] + bytes([0]) + b[5:], wire.WireAxisCountError),
    (lambda b: b[:4] + bytes([17]) + b[5:], wire.WireAxisCountError),
    (lambda b: b[:4] + bytes([1]) + b[5:], wire.WireTruncatedError),  # says 1 axis, carries 2
])
def test_malformed_frames_are_rejected_with_a_typed_error(mutate, error):
    with pytest.raises(error):
        wire.decode(mutate(_sensor(2)))


def test_axis_count_must_match_what_the_receiver_expects():
    assert wire.validate(_sensor(2), expect_axes=2) == wire.SENSOR
    with pytest.raises(wire.WireAxisCountError):
        wire.validate(_sensor(2), expect_axes=3)


def test_bad_control_payloads():
    head = wire.HEADER.pack(wire.MAGIC, wire.WIRE_VERSION, wire.CONTROL, 0, 0)
    for payload in (b"{not json", b"\xff\xfe", b"[1, 2]"):
        with pytest.raises(wire.WirePayloadError):
            wire.decode(head + payload)
    with pytest.raises(wire.WireAxisCountError):
        wire.decode(wire.HEADER.pack(wire.MAGIC, wire.WIRE_VERSION, wire.CONTROL, 1, 0) + b"{}")
    with pytest.raises(wire.WirePayloadError):
        wire.pack_control({"x": "a" * wire.MAX_DATAGRAM})
    assert issubclass(wire.WireError, HalError)


def test_sequence_comparison_wraps():
    assert wire.seq_newer(1, 0) and not wire.seq_newer(0, 1) and not wire.seq_newer(5, 5)
    assert wire.seq_newer(0, 0xFFFFFFFF) and wire.seq_newer(3, 0xFFFFFFF0)
    assert not wire.seq_newer(0xFFFFFFF0, 3)


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=200))
def test_random_bytes_never_crash_the_decoder(data):
    try:
        wire.decode(data)
    except wire.WireError:
        pass


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 2 * wire.sensor_size(2)), st.integers(0, 255))
def test_corrupted_header_bytes_never_crash(cut, byte):
    b = bytearray(_sensor(2))
    b[cut % 6] = byte
    try:
        wire.decode(bytes(b[: max(cut, 1)]))
    except wire.WireError:
        pass
