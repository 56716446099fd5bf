"""Ground truth: the plant's own state beside the measurement, for experiments on an emulated plant.

A real machine has none; an emulator does (the in-process plant, or the emulator process's TRUTH
frames, ``hal.wire``). ``TruthSample`` is what a backend's ``truth()`` returns, one per axis,
updated in place like ``SensorSample``. ``TruthFeed`` is the UDP subscriber of TRUTH frames that a
backend without a wire of its own to the plant (the ``can`` backend against the emulator's CAN face)
attaches when the emulator it talks to offers one (option ``truth_port``).
"""

from __future__ import annotations

import select
import socket
import time
from collections.abc import Sequence
from dataclasses import dataclass

from hal import wire
from hal.errors import HalLinkError


@dataclass(slots=True)
class TruthSample:
    """Ground truth of one axis (SI), updated in place."""

    axis: str
    seq: int = -1
    t_s: float = 0.0
    position_m: float = 0.0
    velocity_m_per_s: float = 0.0
    acceleration_m_per_s2: float = 0.0
    friction_N: float = 0.0
    spool: float = 0.0
    p_head_Pa: float = 0.0
    p_rod_Pa: float = 0.0
    current_A: float = 0.0


def decode_truth(buf: bytearray, n: int, truth: Sequence[TruthSample]) -> int:
    """Fill ``truth`` from the TRUTH frame in ``buf[:n]``; returns its time in ns (-1: wrong size)."""
    if n != wire.truth_size(len(truth)):
        return -1
    _, _, _, _, _, seq, t_ns = wire.TRUTH_HEAD.unpack_from(buf, 0)
    off, size = wire.TRUTH_HEAD.size, wire.TRUTH_AXIS.size
    for k, t in enumerate(truth):
        (t.position_m, t.velocity_m_per_s, t.acceleration_m_per_s2, t.friction_N, t.spool,
         t.p_head_Pa, t.p_rod_Pa, t.current_A) = wire.TRUTH_AXIS.unpack_from(buf, off + size * k)
        t.seq, t.t_s = seq, t_ns * 1e-9
    return t_ns


class TruthFeed:
    """TRUTH frames from an emulator's control port (UDP, loopback), paired by time with the samples.

    ``open()`` subscribes; ``sync(t_s)`` waits (at most ``timeout_s``) for the frame of instant
    ``t_s`` (lockstep: the plant is there already); ``poll()`` takes whatever arrived (real time).
    """

    def __init__(self, host: str, port: int, axes: Sequence[str], timeout_s: float = 2.0) -> None:
        self._addr = (host, int(port))
        self.timeout_s = timeout_s
        self.samples = tuple(TruthSample(axis=ax) for ax in axes)
        self._sock: socket.socket | None = None
        self._buf = bytearray(wire.MAX_DATAGRAM)
        self._t_ns = -1

    def open(self) -> None:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.connect(self._addr)
        s.setblocking(False)
        self._sock = s
        s.send(wire.pack_control({"id": 1, "cmd": "subscribe_truth"}))

    def _take(self) -> bool:
        sock = self._sock
        assert sock is not None
        try:
            n = sock.recv_into(self._buf)
        except BlockingIOError:
            return False
        except OSError as err:
            raise HalLinkError(f"truth feed: {err}") from None
        try:
            if wire.validate(self._buf, n) != wire.TRUTH:
                return True
        except wire.WireError:
            return True
        t_ns = decode_truth(self._buf, n, self.samples)
        if t_ns >= 0:
            self._t_ns = t_ns
        return True

    def poll(self) -> None:
        while self._take():
            pass

    def sync(self, t_s: float) -> None:
        want_ns = round(t_s * 1e9)
        deadline = time.monotonic() + self.timeout_s
        sock = self._sock
        assert sock is not None
        while self._t_ns != want_ns:
            if self._take():
                continue
            left = deadline - time.monotonic()
            if left <= 0:
                raise HalLinkError(f"no TRUTH frame for t = {t_s:.3f} s within {self.timeout_s:.1f} s")
            select.select([sock], [], [], left)

    def close(self) -> None:
        if self._sock is not None:
            try:
                self._sock.send(wire.pack_control({"id": 2, "cmd": "unsubscribe_truth"}))
            except OSError:
                pass
            self._sock.close()
            self._sock = None
