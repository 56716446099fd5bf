"""The UDP datagram format between the ``emulator`` HAL backend and the plant emulator process.

Shared by both ends (``plant_emulator`` imports it from ``hal``; ``hal`` never imports the emulator).
Every datagram is one frame; all integers and floats are **little-endian**, no padding. Layouts are
precompiled ``struct.Struct`` objects; senders ``pack_into`` preallocated ``bytearray`` buffers (the
``*Writer`` classes), so a tick allocates no frame buffer.

Common header (6 bytes, first in every frame)::

    off size type  field
    0   2    u16   magic        0x5448 ("HT" on the wire: 0x48 0x54)
    2   1    u8    version      WIRE_VERSION (2); any other version is rejected (version 1 had no epoch)
    3   1    u8    type         SENSOR=1 COMMAND=2 TRUTH=3 HELLO=4 CONTROL=5 CONTROL_REPLY=6
    4   1    u8    n_axes       1..MAX_AXES for SENSOR/COMMAND/TRUTH; HELLO: client's count or 0; CONTROL*: 0
    5   1    u8    flags        per type, see below (unknown bits must be 0 and are ignored)

Session epoch. Every SENSOR, COMMAND and HELLO frame carries its sender's ``epoch``: a random
non-zero u32 drawn when that process (emulator) or backend instance (daemon) starts, constant for
its life. Sequence numbers count within one epoch: a receiver that sees a new epoch knows its peer
restarted (the plant's state, its watchdog and its sequence started afresh, as a CANopen device
announces with its boot-up message), re-synchronises its sequence tracking instead of dropping
every frame as older than the last one of the dead peer, and reports the restart.

SENSOR (emulator -> daemon), 26 + 10 * n_axes bytes::

    6   4    u32   seq          +1 per frame the emulator produced (wraps at 2**32)
    10  8    u64   t_ns         time of the measurement: CLOCK_MONOTONIC ns in real time,
                                simulated ns since start in lockstep (header flag SF_LOCKSTEP set)
    18  4    u32   cmd_echo     seq of the last COMMAND applied to the plant (0 before the first)
    22  4    u32   epoch        the emulator's session epoch
    per axis i, at 26 + 10 * i:
    +0  4    i32   position     counts of 25 um (the axis calibration's resolution) from the sensor zero
    +4  2    u16   p_head       ADC counts, 12-bit (0..4095)
    +6  2    u16   p_rod        ADC counts, 12-bit (0..4095)
    +8  2    u16   status       ST_* bits below

    status bits: 0 position valid      1 p_head valid        2 p_rod valid
                 3 valve fail-safe active (the amplifier's command watchdog holds the fail-safe current)
                 4 valve stuck         5 supply pressure lost
                 6 valve disabled (last command had its enable flag cleared: fail-safe current applied)
                 7 watchdog expired since the previous frame (latched for one frame; lockstep sees it
                   in the reply to the first command after a stall)
                 8 some fault is injected on this axis (emulator test instrument, never on hardware)
    SENSOR header flags: bit 0 SF_LOCKSTEP (t_ns is simulated time)

COMMAND (daemon -> emulator), 22 + 6 * n_axes bytes::

    6   4    u32   seq          +1 per command (the emulator drops a seq that is not newer than the
                                last it applied; a HELLO, a new client address or a new epoch resets that)
    10  8    u64   t_ns         daemon's clock when sent (diagnostics only)
    18  4    u32   epoch        the daemon backend's session epoch
    per axis i, at 22 + 6 * i:
    +0  4    i32   current_uA   servovalve current in microamps, signed (positive extends)
    +4  2    u16   flags        bit 0 CF_ENABLE (cleared: amplifier disabled, fail-safe current)
    COMMAND header flags: bit 0 CHF_LATCH_ONLY (lockstep: latch the currents, do not advance, no reply;
                                                 real time: ignored)

TRUTH (emulator -> truth subscribers; a test/experiment instrument, no epoch), 18 + 64 * n_axes bytes::

    6   4    u32   seq          the seq of the SENSOR frame of the same instant
    10  8    u64   t_ns         as in SENSOR
    per axis i, at 18 + 64 * i, eight f64, SI:
         position_m, velocity_m_per_s, acceleration_m_per_s2, friction_N, spool (normalised -1..1),
         p_head_Pa, p_rod_Pa, current_A (the current the plant actually holds, after watchdog/faults)

HELLO (daemon -> emulator), 22 bytes: header + u32 seq + u64 t_ns + u32 epoch. Registers the sender as the
peer, resets command-sequence tracking, and is answered with the SENSOR frame of the present instant
(the lockstep client needs one frame before its first command).

CONTROL (request) / CONTROL_REPLY, 6 + len(payload) bytes: header + UTF-8 JSON object, at most
MAX_CONTROL_PAYLOAD bytes. Off the hot path, hence JSON. Request ``{"id": int, "cmd": str, ...}``;
reply ``{"id": same, "ok": bool, "error": str (if not ok), ...}``. Commands:

    ping                                   -> {"pong": true, "t_ns": emulator monotonic ns}
    info                                   -> {"axes": [...], "lockstep": bool, "period_s", "watchdog_ms",
                                               "failsafe_current_A", "wire_version", "epoch"}
    status                                 -> info + {"faults": {...}, "link": {...}, "counters": {...}}
    subscribe_truth / unsubscribe_truth    -> the sender gets (stops getting) TRUTH frames every tick
    fault  {"kind": K, "axis": name|null, ...args}   (axis null: every axis; link faults are global)
        dropout                            position valid cleared, counts no longer updated
        stuck        [value_counts]        position frozen (at its present value or value_counts), still "valid"
        spikes       amplitude_counts, probability   +-amplitude added to a sample with that probability
        open_circuit [which: head|rod|both]  pressure ADC reads 0 and is invalid
        supply_loss  [pressure_Pa]         the plant's supply pressure drops (default 0.3 MPa)
        valve_stuck  [current_A]           the current the plant holds is frozen (present value or given)
        delay        ms                    one-way delay added to each direction (commands and sensor frames)
        loss         fraction              probability of dropping each command and each sensor frame
    clear  {"axis": name|null, "kind": K|null}  remove faults (all by default)

Malformed datagrams raise a ``WireError`` subclass (never anything else), so a receiver can count
and drop them.
"""

from __future__ import annotations

import enum
import json
import os
import struct
from dataclasses import dataclass, field
from typing import Any

from hal.errors import HalError

MAGIC = 0x5448
WIRE_VERSION = 2
MAX_AXES = 16
MAX_DATAGRAM = 2048
MAX_CONTROL_PAYLOAD = MAX_DATAGRAM - 6


class MsgType(enum.IntEnum):
    SENSOR = 1
    COMMAND = 2
    TRUTH = 3
    HELLO = 4
    CONTROL = 5
    CONTROL_REPLY = 6


SENSOR = MsgType.SENSOR.value
COMMAND = MsgType.COMMAND.value
TRUTH = MsgType.TRUTH.value
HELLO = MsgType.HELLO.value
CONTROL = MsgType.CONTROL.value
CONTROL_REPLY = MsgType.CONTROL_REPLY.value


class Status(enum.IntFlag):
    """Per-axis SENSOR status bits (plain ints below for the hot path)."""

    POSITION_VALID = 1 << 0
    P_HEAD_VALID = 1 << 1
    P_ROD_VALID = 1 << 2
    VALVE_FAILSAFE = 1 << 3
    VALVE_STUCK = 1 << 4
    SUPPLY_LOST = 1 << 5
    VALVE_DISABLED = 1 << 6
    WATCHDOG_EXPIRED = 1 << 7
    FAULT_INJECTED = 1 << 8


ST_POSITION_VALID = int(Status.POSITION_VALID)
ST_P_HEAD_VALID = int(Status.P_HEAD_VALID)
ST_P_ROD_VALID = int(Status.P_ROD_VALID)
ST_VALVE_FAILSAFE = int(Status.VALVE_FAILSAFE)
ST_VALVE_STUCK = int(Status.VALVE_STUCK)
ST_SUPPLY_LOST = int(Status.SUPPLY_LOST)
ST_VALVE_DISABLED = int(Status.VALVE_DISABLED)
ST_WATCHDOG_EXPIRED = int(Status.WATCHDOG_EXPIRED)
ST_FAULT_INJECTED = int(Status.FAULT_INJECTED)

SF_LOCKSTEP = 1  # SENSOR/TRUTH header flag
CHF_LATCH_ONLY = 1  # COMMAND header flag
CF_ENABLE = 1  # COMMAND per-axis flag

HEADER = struct.Struct("<HBBBB")
SENSOR_HEAD = struct.Struct("<HBBBBIQII")  # ..., seq, t_ns, cmd_echo, epoch
SENSOR_AXIS = struct.Struct("<iHHH")
COMMAND_HEAD = struct.Struct("<HBBBBIQI")  # ..., seq, t_ns, epoch
COMMAND_AXIS = struct.Struct("<iH")
TRUTH_HEAD = struct.Struct("<HBBBBIQ")
TRUTH_AXIS = struct.Struct("<8d")
HELLO_FRAME = struct.Struct("<HBBBBIQI")  # ..., seq, t_ns, epoch
#: Index of ``epoch`` in ``SENSOR_HEAD.unpack_from`` / ``COMMAND_HEAD`` / ``HELLO_FRAME`` tuples.
SENSOR_EPOCH, COMMAND_EPOCH, HELLO_EPOCH = 8, 7, 7

I32_MIN, I32_MAX = -(2**31), 2**31 - 1
U32_MASK = 0xFFFFFFFF


def sensor_size(n_axes: int) -> int:
    return SENSOR_HEAD.size + SENSOR_AXIS.size * n_axes


def command_size(n_axes: int) -> int:
    return COMMAND_HEAD.size + COMMAND_AXIS.size * n_axes


def truth_size(n_axes: int) -> int:
    return TRUTH_HEAD.size + TRUTH_AXIS.size * n_axes


def new_epoch() -> int:
    """A session epoch: random, non-zero, u32 (two starts share one with probability 2**-32)."""
    return int.from_bytes(os.urandom(4), "little") or 1


def seq_newer(a: int, b: int) -> bool:
    """True if u32 sequence ``a`` is after ``b`` (serial-number arithmetic, RFC 1982)."""
    d = (a - b) & U32_MASK
    return 0 < d < 0x80000000


# -- errors ------------------------------------------------------------------------------------------
class WireError(HalError):
    """A datagram that is not a valid frame of this protocol version."""


class WireTruncatedError(WireError):
    """Shorter than a header, or its length does not match its type and axis count."""


class WireMagicError(WireError):
    """Not a hydrotrack frame (wrong magic)."""


class WireVersionError(WireError):
    """A hydrotrack frame of another protocol version."""


class WireTypeError(WireError):
    """Unknown message type, or a type the receiver does not accept."""


class WireAxisCountError(WireError):
    """Axis count outside 1..MAX_AXES, or not the count the receiver expects."""


class WirePayloadError(WireError):
    """A CONTROL payload that is not a UTF-8 JSON object."""


_FIXED = {HELLO: HELLO_FRAME.size}
_PER_AXIS = {
    SENSOR: (SENSOR_HEAD.size, SENSOR_AXIS.size),
    COMMAND: (COMMAND_HEAD.size, COMMAND_AXIS.size),
    TRUTH: (TRUTH_HEAD.size, TRUTH_AXIS.size),
}


def validate(buf: bytes | bytearray | memoryview, nbytes: int | None = None,
             expect_axes: int | None = None) -> int:
    """Check header and length of the frame in ``buf[:nbytes]``; return its type. Raises ``WireError``.

    ``expect_axes``: if given, SENSOR/COMMAND/TRUTH frames must carry exactly that many axes.
    """
    n = len(buf) if nbytes is None else nbytes
    if n < HEADER.size:
        raise WireTruncatedError(f"datagram of {n} bytes is shorter than the {HEADER.size}-byte header")
    magic, version, mtype, n_axes, _flags = HEADER.unpack_from(buf, 0)
    if magic != MAGIC:
        raise WireMagicError(f"bad magic 0x{magic:04x} (expected 0x{MAGIC:04x})")
    if version != WIRE_VERSION:
        raise WireVersionError(f"wire version {version} (this end speaks {WIRE_VERSION})")
    sizes = _PER_AXIS.get(mtype)
    if sizes is not None:
        if not 1 <= n_axes <= MAX_AXES:
            raise WireAxisCountError(f"{MsgType(mtype).name} frame with {n_axes} axes (1..{MAX_AXES})")
        if expect_axes is not None and n_axes != expect_axes:
            raise WireAxisCountError(f"{MsgType(mtype).name} frame with {n_axes} axes, expected {expect_axes}")
        want = sizes[0] + sizes[1] * n_axes
        if n != want:
            raise WireTruncatedError(f"{MsgType(mtype).name} frame of {n} bytes, {n_axes} axes need {want}")
        return mtype
    if mtype in _FIXED:
        if n != _FIXED[mtype]:
            raise WireTruncatedError(f"HELLO frame of {n} bytes, expected {_FIXED[mtype]}")
        return mtype
    if mtype in (CONTROL, CONTROL_REPLY):
        if n_axes != 0:
            raise WireAxisCountError(f"control frame with axis count {n_axes} (must be 0)")
        if n - HEADER.size > MAX_CONTROL_PAYLOAD:
            raise WireTruncatedError(f"control payload of {n - HEADER.size} bytes exceeds {MAX_CONTROL_PAYLOAD}")
        return mtype
    raise WireTypeError(f"unknown message type {mtype}")


# -- writers (preallocated) ----------------------------------------------------------------------------
class _FrameWriter:
    """One preallocated buffer per frame kind: packing a frame never allocates."""

    __slots__ = ("n_axes", "buf", "view", "size", "epoch")

    def __init__(self, n_axes: int, epoch: int = 0) -> None:
        _check_axes(n_axes)
        self.n_axes = n_axes
        self.epoch = epoch & U32_MASK  # the sender's session epoch (SENSOR, COMMAND)
        self.size = self._size(n_axes)
        self.buf = bytearray(self.size)
        self.view = memoryview(self.buf)

    @staticmethod
    def _size(n_axes: int) -> int:
        raise NotImplementedError


class SensorWriter(_FrameWriter):
    """Builds SENSOR frames in one preallocated buffer: ``axis()`` for each axis, then ``head()``."""

    __slots__ = ()
    _size = staticmethod(sensor_size)

    def head(self, seq: int, t_ns: int, cmd_echo: int, flags: int = 0) -> memoryview:
        SENSOR_HEAD.pack_into(self.buf, 0, MAGIC, WIRE_VERSION, SENSOR, self.n_axes, flags,
                              seq & U32_MASK, t_ns, cmd_echo & U32_MASK, self.epoch)
        return self.view

    def axis(self, i: int, position_counts: int, p_head_counts: int, p_rod_counts: int, status: int) -> None:
        if position_counts < I32_MIN:
            position_counts = I32_MIN
        elif position_counts > I32_MAX:
            position_counts = I32_MAX
        SENSOR_AXIS.pack_into(self.buf, SENSOR_HEAD.size + SENSOR_AXIS.size * i, position_counts,
                              p_head_counts & 0xFFFF, p_rod_counts & 0xFFFF, status & 0xFFFF)


class CommandWriter(_FrameWriter):
    """Builds COMMAND frames in one preallocated buffer: ``axis()`` for each axis, then ``head()``."""

    __slots__ = ()
    _size = staticmethod(command_size)

    def head(self, seq: int, t_ns: int, flags: int = 0) -> memoryview:
        COMMAND_HEAD.pack_into(self.buf, 0, MAGIC, WIRE_VERSION, COMMAND, self.n_axes, flags,
                               seq & U32_MASK, t_ns, self.epoch)
        return self.view

    def axis(self, i: int, current_A: float, enable: bool) -> None:
        ua = round(current_A * 1e6)
        if ua < I32_MIN:
            ua = I32_MIN
        elif ua > I32_MAX:
            ua = I32_MAX
        COMMAND_AXIS.pack_into(self.buf, COMMAND_HEAD.size + COMMAND_AXIS.size * i, ua,
                               CF_ENABLE if enable else 0)


class TruthWriter(_FrameWriter):
    __slots__ = ()
    _size = staticmethod(truth_size)

    def head(self, seq: int, t_ns: int, flags: int = 0) -> memoryview:
        TRUTH_HEAD.pack_into(self.buf, 0, MAGIC, WIRE_VERSION, TRUTH, self.n_axes, flags, seq & U32_MASK, t_ns)
        return self.view

    def axis(self, i: int, position_m: float, velocity_m_per_s: float, acceleration_m_per_s2: float,
             friction_N: float, spool: float, p_head_Pa: float, p_rod_Pa: float, current_A: float) -> None:
        TRUTH_AXIS.pack_into(self.buf, TRUTH_HEAD.size + TRUTH_AXIS.size * i, position_m, velocity_m_per_s,
                             acceleration_m_per_s2, friction_N, spool, p_head_Pa, p_rod_Pa, current_A)


def _check_axes(n_axes: int) -> None:
    if not 1 <= n_axes <= MAX_AXES:
        raise WireAxisCountError(f"axis count {n_axes} outside 1..{MAX_AXES}")


def pack_hello(seq: int, t_ns: int, n_axes: int = 0, epoch: int = 0) -> bytes:
    return HELLO_FRAME.pack(MAGIC, WIRE_VERSION, HELLO, n_axes, 0, seq & U32_MASK, t_ns, epoch & U32_MASK)


def pack_control(obj: dict[str, Any], reply: bool = False) -> bytes:
    payload = json.dumps(obj, separators=(",", ":")).encode()
    if len(payload) > MAX_CONTROL_PAYLOAD:
        raise WirePayloadError(f"control payload of {len(payload)} bytes exceeds {MAX_CONTROL_PAYLOAD}")
    return HEADER.pack(MAGIC, WIRE_VERSION, CONTROL_REPLY if reply else CONTROL, 0, 0) + payload


def unpack_control(buf: bytes | bytearray | memoryview, nbytes: int | None = None) -> dict[str, Any]:
    """The JSON object of a validated CONTROL/CONTROL_REPLY frame. Raises ``WirePayloadError``."""
    n = len(buf) if nbytes is None else nbytes
    try:
        obj = json.loads(bytes(buf[HEADER.size:n]).decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as err:
        raise WirePayloadError(f"control payload is not UTF-8 JSON: {err}") from None
    if not isinstance(obj, dict):
        raise WirePayloadError(f"control payload is a JSON {type(obj).__name__}, not an object")
    return obj


# -- decoded frames (tests, tools: allocate freely) ---------------------------------------------------
@dataclass(slots=True)
class SensorAxis:
    position_counts: int
    p_head_counts: int
    p_rod_counts: int
    status: int


@dataclass(slots=True)
class SensorFrame:
    seq: int
    t_ns: int
    cmd_echo: int
    flags: int
    axes: list[SensorAxis] = field(default_factory=list)
    epoch: int = 0


@dataclass(slots=True)
class CommandAxis:
    current_uA: int
    flags: int

    @property
    def current_A(self) -> float:
        return self.current_uA * 1e-6

    @property
    def enable(self) -> bool:
        return bool(self.flags & CF_ENABLE)


@dataclass(slots=True)
class CommandFrame:
    seq: int
    t_ns: int
    flags: int
    axes: list[CommandAxis] = field(default_factory=list)
    epoch: int = 0


@dataclass(slots=True)
class TruthAxis:
    position_m: float
    velocity_m_per_s: float
    acceleration_m_per_s2: float
    friction_N: float
    spool: float
    p_head_Pa: float
    p_rod_Pa: float
    current_A: float


@dataclass(slots=True)
class TruthFrame:
    seq: int
    t_ns: int
    flags: int
    axes: list[TruthAxis] = field(default_factory=list)


@dataclass(slots=True)
class HelloFrame:
    seq: int
    t_ns: int
    n_axes: int
    epoch: int = 0


@dataclass(slots=True)
class ControlMessage:
    reply: bool
    body: dict[str, Any]


Frame = SensorFrame | CommandFrame | TruthFrame | HelloFrame | ControlMessage


def decode(buf: bytes | bytearray | memoryview, nbytes: int | None = None) -> Frame:
    """Validate and decode any frame into a dataclass (allocates; not for the tick)."""
    n = len(buf) if nbytes is None else nbytes
    mtype = validate(buf, n)
    if mtype == SENSOR:
        _, _, _, na, flags, seq, t_ns, echo, epoch = SENSOR_HEAD.unpack_from(buf, 0)
        axes = [SensorAxis(*SENSOR_AXIS.unpack_from(buf, SENSOR_HEAD.size + SENSOR_AXIS.size * i))
                for i in range(na)]
        return SensorFrame(seq, t_ns, echo, flags, axes, epoch)
    if mtype == COMMAND:
        _, _, _, na, flags, seq, t_ns, epoch = COMMAND_HEAD.unpack_from(buf, 0)
        caxes = [CommandAxis(*COMMAND_AXIS.unpack_from(buf, COMMAND_HEAD.size + COMMAND_AXIS.size * i))
                 for i in range(na)]
        return CommandFrame(seq, t_ns, flags, caxes, epoch)
    if mtype == TRUTH:
        _, _, _, na, flags, seq, t_ns = TRUTH_HEAD.unpack_from(buf, 0)
        taxes = [TruthAxis(*TRUTH_AXIS.unpack_from(buf, TRUTH_HEAD.size + TRUTH_AXIS.size * i))
                 for i in range(na)]
        return TruthFrame(seq, t_ns, flags, taxes)
    if mtype == HELLO:
        _, _, _, na, _, seq, t_ns, epoch = HELLO_FRAME.unpack_from(buf, 0)
        return HelloFrame(seq, t_ns, na, epoch)
    return ControlMessage(mtype == CONTROL_REPLY, unpack_control(buf, n))
