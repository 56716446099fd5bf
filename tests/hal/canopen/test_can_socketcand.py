"""The socketcand endpoint against python-can's own ``socketcand`` client (loopback only)."""

from __future__ import annotations

import logging
import threading
import time

import can
import pytest

from plant_emulator.can_face.transport import SocketcandServer, format_error, format_frame, parse_send

logging.getLogger("can.interfaces.socketcand.socketcand").setLevel(logging.ERROR)


def test_protocol_strings():
    # linux-can/socketcand state_raw.c: "< frame %03X %ld.%06ld " + "%02X" per byte + " >"
    assert format_frame(0x182, bytes([0x70, 0x17, 0, 0, 0]), 23.424242) == b"< frame 182 23.424242 7017000000 >"
    assert format_frame(0x080, b"", 1.5) == b"< frame 080 1.500000  >"  # empty data: two spaces
    assert format_frame(0x1AAAAAAA, b"\x01", 2.0) == b"< frame 1AAAAAAA 2.000000 01 >"
    assert format_error(0x040, 3.25) == b"< error 040 3.250000 >"
    # python-can sends "< send 123 2 1 f1 >" (length and bytes in hex, bytes unpadded)
    assert parse_send("send 123 2 1 f1") == (0x123, bytes([0x01, 0xF1]))
    assert parse_send("send 080 0") == (0x080, b"")
    assert parse_send("send 123 3 1 2") is None  # length and bytes disagree
    assert parse_send("send xyz 0") is None


class _Served:
    def __init__(self) -> None:
        self.server = SocketcandServer("127.0.0.1", 0, "can0")
        self.received: list[tuple[int, bytes]] = []
        self._run = True
        self._t = threading.Thread(target=self._loop, daemon=True)

    def _loop(self) -> None:
        while self._run:
            frames, _ = self.server.receive(0.005)
            self.received.extend(frames)

    def __enter__(self) -> _Served:
        self._t.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._run = False
        self._t.join(2)
        self.server.close()


def _bus(port: int) -> can.BusABC:
    return can.Bus(interface="socketcand", host="127.0.0.1", port=port, channel="can0", tcp_tune=True)


def test_python_can_clients_share_one_bus():
    with _Served() as s:
        a, b = _bus(s.server.port), _bus(s.server.port)
        try:
            time.sleep(0.1)  # a client that has not sent anything gets frames 50 ms after its handshake
            a.send(can.Message(arbitration_id=0x080, data=b"", is_extended_id=False))  # a SYNC: no data
            a.send(can.Message(arbitration_id=0x201, data=bytes([7, 0, 0xED, 0x11]), is_extended_id=False))
            got = [b.recv(2.0), b.recv(2.0)]
            assert [(m.arbitration_id, bytes(m.data)) for m in got] == [(0x080, b""),
                                                                        (0x201, bytes([7, 0, 0xED, 0x11]))]
            assert not any(m.is_extended_id for m in got)
            assert a.recv(0.1) is None  # never back to its sender
            s.server.transmit([(0x182, bytes([0x70, 0x17, 0, 0, 0]))])  # a device's frame reaches every client
            for bus in (a, b):
                m = bus.recv(2.0)
                assert m is not None and m.arbitration_id == 0x182 and bytes(m.data) == bytes([0x70, 0x17, 0, 0, 0])
                assert abs(m.timestamp - time.time()) < 5.0
            deadline = time.monotonic() + 2.0
            while len(s.received) < 2 and time.monotonic() < deadline:
                time.sleep(0.01)
            assert s.received == [(0x080, b""), (0x201, bytes([7, 0, 0xED, 0x11]))]
            s.server.transmit_error(0x040)
            m = a.recv(2.0)
            assert m is not None and m.is_error_frame and m.arbitration_id & 0x040
        finally:
            a.shutdown()
            b.shutdown()


def test_wrong_channel_is_refused():
    with _Served() as s, pytest.raises(can.CanError):
        can.Bus(interface="socketcand", host="127.0.0.1", port=s.server.port, channel="vcan9")
