"""The ``emulator`` HAL backend: a UDP client of the plant emulator process (``hal.wire``).

Options:

- ``host`` (default ``127.0.0.1``), ``port`` (default 47100)
- ``lockstep`` (bool, default False): must match the emulator's mode (checked at ``open()``). In
  lockstep ``write()`` sends the command and waits for the SENSOR frame of the next instant.
- ``timeout_ms`` (default 100): lockstep reply time-out, control-request time-out, and link-lost
  detection in real time (no SENSOR frame for this long -> ``HalLinkError`` from ``read()``).
- ``calibration``: ``AxisCalibration`` fields, either one mapping for every axis or
  ``{axis: {field: value}}``. Defaults are the emulator's plant sensor defaults (``config/plant.toml``:
  25 um, 20 MPa over 4095 counts), which are ``AxisCalibration``'s defaults; this module never imports
  ``plant_emulator``.

``truth()`` (also ``subscribe_truth()``) asks the emulator for TRUTH frames; the returned per-axis
``TruthSample`` objects are updated in place by ``read()`` (and while a lockstep ``write()`` waits),
so an experiment sees the ground truth of the same instant as the sensor sample. ``plant_faults()`` is
the frame's status bits that no sample field carries (spool stuck, supply lost); ``status()`` the
emulator's own status (its counters: ``watchdog_trips``, ...). Without ``host``/``port`` the
opener can start the emulator process for the run (``spawns_for``; ``hal.open_backend``).
"""

from __future__ import annotations

import array
import dataclasses
import errno
import fcntl
import itertools
import select
import socket
import struct
import termios
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

import hal
from hal import wire
from hal.backends.tick_socket import TickSocket
from hal.calibration import AxisCalibration
from hal.errors import HalConfigError, HalLinkError, HalOpenError, HalOptionsError
from hal.options import option_errors
from hal.sample import SensorSample, ValveCommand
from hal.truth import TruthSample, decode_truth

DEFAULT_PORT = 47100
_CAL_FIELDS = frozenset(f.name for f in dataclasses.fields(AxisCalibration))


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class CalibrationOptions(_Strict):
    """``AxisCalibration``'s fields with the ranges a real transducer has."""

    position_resolution_m: float = Field(25e-6, gt=0, le=1e-3, description="a position count (1 um .. 1 mm)")
    position_offset_m: float = Field(0.0, ge=-10.0, le=10.0)
    pressure_full_scale_Pa: float = Field(20.0e6, gt=0, le=100e6, description="transducer span (1000 bar at most)")
    pressure_zero_counts: int = Field(0, ge=0)
    pressure_span_counts: int = Field(4095, ge=1, le=2**31 - 1, description="ADC counts over the span")
    position_min_counts: int = Field(-(2**31), ge=-(2**31))
    position_max_counts: int = Field(2**31 - 1, le=2**31 - 1)

    @model_validator(mode="after")
    def _order(self) -> CalibrationOptions:
        if self.pressure_zero_counts >= self.pressure_span_counts:
            raise ValueError("pressure_zero_counts must be below pressure_span_counts")
        if self.position_min_counts >= self.position_max_counts:
            raise ValueError("position_min_counts must be below position_max_counts")
        return self


class EmulatorOptions(_Strict):
    host: str = Field("127.0.0.1", min_length=1)
    port: int = Field(DEFAULT_PORT, ge=1, le=65535)
    lockstep: bool = False
    # 10 s: a real-time link silent that long is long lost (the loop's own stale check is ms).
    timeout_ms: float = Field(100.0, gt=0, le=10_000.0)
    calibration: dict[str, Any] | None = None


@dataclass(frozen=True, slots=True)
class ResolvedEmulatorOptions:
    options: EmulatorOptions
    calibrations: tuple[AxisCalibration, ...]


def parse_emulator_options(axes: Sequence[str], options: Mapping[str, Any]) -> ResolvedEmulatorOptions:
    """Validate the ``emulator`` backend's options (``HalOptionsError`` naming each bad one)."""
    try:
        o = EmulatorOptions.model_validate(dict(options))
    except ValidationError as exc:
        raise HalOptionsError(option_errors(exc, EmulatorOptions), "emulator backend: ") from None
    spec = o.calibration
    if spec is None:
        return ResolvedEmulatorOptions(o, tuple(AxisCalibration() for _ in axes))
    # Either one mapping for every axis or {axis: {field: value}}.
    per_axis = bool(spec) and set(spec) <= set(axes) and all(isinstance(v, Mapping) for v in spec.values())
    cals, errors = [], []
    for ax in axes:
        fields = spec.get(ax, {}) if per_axis else spec
        loc = ("calibration", ax) if per_axis else ("calibration",)
        try:
            c = CalibrationOptions.model_validate(dict(fields))
        except ValidationError as exc:
            errors += option_errors(exc, CalibrationOptions, loc)
            continue
        cals.append(AxisCalibration(**c.model_dump()))
    if errors:
        raise HalOptionsError(list(dict.fromkeys(errors)), "emulator backend: ")
    return ResolvedEmulatorOptions(o, tuple(cals))


# ``plant_faults()`` text by the frame's stuck/supply bits: a table of fixed strings, looked up per tick.
_PLANT_BITS = wire.ST_VALVE_STUCK | wire.ST_SUPPLY_LOST
_PLANT_TEXT = {0: "", wire.ST_VALVE_STUCK: "valve spool stuck", wire.ST_SUPPLY_LOST: "supply pressure lost",
               _PLANT_BITS: "valve spool stuck; supply pressure lost"}
_ST_POSITION_VALID, _ST_P_HEAD_VALID = wire.ST_POSITION_VALID, wire.ST_P_HEAD_VALID
_ST_P_ROD_VALID, _ST_VALVE_FAILSAFE = wire.ST_P_ROD_VALID, wire.ST_VALVE_FAILSAFE
_MAGIC, _WIRE_VERSION, _SENSOR, _SENSOR_EPOCH = wire.MAGIC, wire.WIRE_VERSION, wire.SENSOR, wire.SENSOR_EPOCH
_FIONREAD = termios.FIONREAD  # SIOCINQ on a UDP socket: the size of the next datagram, 0 when none


class EmulatorBackend(hal.HalBackend):
    name: ClassVar[str] = "emulator"
    #: The tick's receive and send through ``TickSocket`` (GIL held, one syscall each) where it is
    #: available; False: the socket's own methods (FIONREAD + ``recv_into``, ``send``). Tests run both.
    use_tick_socket: ClassVar[bool] = True
    #: Datagrams one ``TickSocket.receive()`` takes at most (more waiting: it is called again).
    TICK_BUFFERS: ClassVar[int] = 8

    @classmethod
    def spawns_for(cls, options: Mapping[str, Any]) -> bool:
        return "host" not in options and "port" not in options

    def __init__(self, axes: Sequence[str], options: Mapping[str, Any], sample_period_s: float) -> None:
        super().__init__(axes, options, sample_period_s)
        resolved = self.parse_options(self.axes, self.options, self.sample_period_s)
        o = resolved.options
        self.host = o.host
        self.port = o.port
        # Per instance: the same class talks to a real-time or a lockstep emulator.
        self.lockstep = o.lockstep
        self.timeout_s = o.timeout_ms * 1e-3
        self._cal = resolved.calibrations
        #: What a second daemon must not share with this one (``daemon/runtime/instance_lock.py``).
        self.endpoint = f"udp:{self.host}:{self.port}"
        n = len(self.axes)
        self._sock: socket.socket | None = None
        self._samples = tuple(SensorSample(axis=ax) for ax in self.axes)
        self._truth: tuple[TruthSample, ...] | None = None
        #: Our session epoch, in every COMMAND and HELLO (hal/wire.py).
        self.epoch = wire.new_epoch()
        #: The emulator's session epoch (from ``info`` and every SENSOR frame); a new one means the
        #: emulator restarted: see ``_peer_restarted``.
        self.peer_epoch: int | None = None
        self._restart_text = ""  # set when a restart was seen, raised once by the next read()
        self._cw = wire.CommandWriter(n, self.epoch)
        self._n_axes = n
        self._sensor_size = wire.sensor_size(n)
        # A SENSOR frame of our axis count in one unpack: the header's nine fields, then four per
        # axis (wire.SENSOR_HEAD + n x wire.SENSOR_AXIS, the same little-endian layout).
        self._sensor_unpack = struct.Struct(wire.SENSOR_HEAD.format + wire.SENSOR_AXIS.format[1:] * n).unpack_from
        # Per axis, the calibration's constants for the tick's inline conversion: the same
        # arithmetic as ``AxisCalibration.position_m``/``pressure_Pa``, so the same floats.
        self._cal_terms = tuple((c.position_offset_m, c.position_resolution_m, c.pressure_zero_counts,
                                 c.pressure_full_scale_Pa / c.pressure_span_counts) for c in self._cal)
        self._rx = bytearray(wire.MAX_DATAGRAM)
        #: The newest SENSOR frame's fields (``_sensor_unpack``), decoded into the samples by ``read()``.
        self._best: tuple = ()
        self._have_best = False
        # FIONREAD's answer: the size of the next waiting datagram, 0 when none (see ``_drain``).
        self._pending = array.array("i", [0])
        self._fd = -1
        self._tick: TickSocket | None = None
        # A frame overdue by this much makes ``read()`` try one receive regardless (``_probe``).
        self._overdue_s = 2.0 * self.sample_period_s
        self._last_seq: int | None = None
        self._last_echo = 0
        self._cmd_seq = 0
        self._last_rx_s = 0.0
        self._replies: dict[int, dict[str, Any]] = {}
        self._ids = itertools.count(1)
        self.counters = {"rx_bad": 0, "rx_stale": 0, "frames": 0, "lockstep_timeouts": 0, "peer_restarts": 0}
        self.remote_info: dict[str, Any] = {}
        #: Raw ``hal.wire`` ST_* bits of each axis in the newest decoded frame (stuck, supply lost, ...).
        self.status_bits = [0] * n
        self._faults = [""] * n

    @classmethod
    def parse_options(cls, axes: Sequence[str], options: Mapping[str, Any],
                      sample_period_s: float) -> ResolvedEmulatorOptions:
        return parse_emulator_options(axes, options)

    # -- lifecycle -------------------------------------------------------------------------------
    def open(self) -> None:
        if not self._should_open():
            return
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            s.connect((self.host, self.port))  # the kernel then drops datagrams from anyone else
            s.setblocking(False)
        except OSError as err:
            s.close()
            raise HalOpenError(f"emulator backend: cannot reach {self.host}:{self.port}: {err}") from None
        self._sock = s
        self._fd = s.fileno()
        if self.use_tick_socket and TickSocket.available():
            self._tick = TickSocket(self._fd, self.TICK_BUFFERS, wire.MAX_DATAGRAM, self._cw.buf)
        try:
            info = self._control("info")
        except HalLinkError as err:
            self._drop_socket()
            raise HalOpenError(f"emulator backend: no emulator speaking wire version {wire.WIRE_VERSION} at "
                               f"{self.host}:{self.port} ({err})") from None
        self.remote_info = info
        epoch = info.get("epoch")
        self.peer_epoch = epoch if isinstance(epoch, int) else None
        problems = []
        if list(info.get("axes", [])) != list(self.axes):
            problems.append(f"emulator axes {info.get('axes')} != configured {list(self.axes)}")
        if bool(info.get("lockstep")) != self.lockstep:
            problems.append(f"emulator lockstep={info.get('lockstep')} but backend lockstep={self.lockstep}")
        if abs(float(info.get("period_s", self.sample_period_s)) - self.sample_period_s) > 1e-12:
            problems.append(f"emulator period {info.get('period_s')} s != sample period {self.sample_period_s} s")
        if problems:
            self._drop_socket()
            raise HalOpenError("emulator backend: " + "; ".join(problems))
        # HELLO: become the emulator's peer and get the frame of the present instant.
        s.send(wire.pack_hello(0, time.monotonic_ns(), len(self.axes), self.epoch))
        try:
            self._wait(lambda: self._have_best, "first SENSOR frame")
        except HalLinkError as err:
            self._drop_socket()
            raise HalOpenError(f"emulator backend: {err}") from None
        self._decode_best()
        self.is_open = True

    def _drop_socket(self) -> None:
        if self._sock is not None:
            self._tick = None
            self._sock.close()
            self._sock = None

    # -- receive -----------------------------------------------------------------------------------
    def _drain(self) -> int:
        """Take every waiting datagram; keep the newest SENSOR frame, apply TRUTH, stash replies.
        Returns how many datagrams it took.

        With ``TickSocket`` (the default where it is available) it is one ``recvmmsg`` for every
        waiting datagram, with the GIL held (hal/backends/tick_socket.py: why the GIL matters), and
        a zero-length datagram is just a datagram of length 0.

        Without it, each ``recv_into`` is asked for only once FIONREAD says a datagram waits (the
        size of the next one; 0 when none), so an empty socket costs one ioctl and no exception:
        ``recv_into`` on a non-blocking socket says "empty" only by raising ``BlockingIOError``, an
        exception object and its traceback per tick. Measured on this VM (``python -m bench
        tick-cost``): ioctl 0.27 us, a receive 0.33 us, the raising receive 0.76 us; the ctypes
        ``recvmmsg`` 0.95 us. A zero-length datagram also reads as 0 to FIONREAD; ``_probe`` takes
        it when a frame is overdue (it would otherwise hold every frame behind it back)."""
        tick = self._tick
        if tick is not None:
            return self._drain_tick(tick)
        ioctl, fd, pending = fcntl.ioctl, self._fd, self._pending
        taken = 0
        while True:
            try:
                ioctl(fd, _FIONREAD, pending)
            except OSError as err:
                raise HalLinkError(f"emulator link error: {err}") from None
            if not pending[0]:
                return taken
            self._receive()
            taken += 1

    def _drain_tick(self, tick: TickSocket) -> int:
        taken = 0
        while True:
            try:
                n = tick.receive()
            except OSError as err:
                raise self._link_error(err) from None
            bufs = tick.buffers
            for i in range(n):
                self._take(bufs[i], tick.length(i))
            taken += n
            if n < tick.count:
                return taken

    def _link_error(self, err: OSError) -> HalLinkError:
        if err.errno == errno.ECONNREFUSED:
            return HalLinkError(f"emulator at {self.host}:{self.port} is gone (connection refused)")
        return HalLinkError(f"emulator link error: {err}")

    def _probe(self) -> None:
        """One receive whatever FIONREAD said, then the rest: off the steady path (a frame overdue,
        or ``select`` saw the socket readable and ``_drain`` found nothing). It takes a zero-length
        datagram, and it is where a refused or broken link raises even while we send nothing."""
        if self._receive():
            self._drain()

    def _receive(self) -> bool:
        """Receive one datagram and take it; False when there was none."""
        sock = self._sock
        assert sock is not None
        rx = self._rx
        try:
            n = sock.recv_into(rx)
        except (BlockingIOError, InterruptedError):
            return False
        except OSError as err:
            raise self._link_error(err) from None
        self._take(rx, n)
        return True

    def _take(self, rx: bytearray, n: int) -> None:
        """Take one received datagram of ``n`` bytes in ``rx``."""
        if n == self._sensor_size:  # the steady case: one SENSOR frame of our axes, one unpack
            f = self._sensor_unpack(rx)
            if f[0] == _MAGIC and f[1] == _WIRE_VERSION and f[2] == _SENSOR and f[3] == self._n_axes:
                seq = f[5]
                if f[_SENSOR_EPOCH] != self.peer_epoch:
                    self._peer_restarted(f[_SENSOR_EPOCH])
                elif self._last_seq is not None and not wire.seq_newer(seq, self._last_seq):
                    self.counters["rx_stale"] += 1  # reordered or duplicated: older than what we hold
                    return
                self._last_seq = seq
                self._best = f
                self._have_best = True
                self._last_rx_s = time.monotonic()
                self.counters["frames"] += 1
                return
        self._take_other(rx, n)

    def _take_other(self, rx: bytearray, n: int) -> None:
        """Anything but a well-formed SENSOR frame of our axis count: validated in full."""
        try:
            mtype = wire.validate(rx, n)
        except wire.WireError:
            self.counters["rx_bad"] += 1
            return
        if mtype == wire.SENSOR:
            self.counters["rx_bad"] += 1  # another axis count (ours took the fast path)
        elif mtype == wire.TRUTH:
            if self._truth is not None:
                self._decode_truth(rx, n)
        elif mtype == wire.CONTROL_REPLY:
            try:
                reply = wire.unpack_control(rx, n)
            except wire.WireError:
                self.counters["rx_bad"] += 1
                return
            rid = reply.get("id")
            if isinstance(rid, int):
                self._replies[rid] = reply
        else:
            self.counters["rx_bad"] += 1

    def _peer_restarted(self, epoch: int) -> None:
        """A SENSOR frame of another session: the emulator restarted (or another one took the port).
        Its sequence starts afresh, so sequence tracking restarts with this frame (before, every new
        frame was dropped as older than the dead emulator's last one, for as long as that one had
        run). The next ``read()`` raises ``HalLinkError`` once: its plant state and valve watchdog
        started over behind the loop's back, so the loop faults (hal_link_lost) even if the restart
        was quicker than the link time-out; a ``reset`` then finds fresh samples."""
        if self.peer_epoch is not None:
            self.counters["peer_restarts"] += 1
            self._restart_text = (f"emulator at {self.host}:{self.port} restarted (session 0x{self.peer_epoch:08x} "
                                  f"-> 0x{epoch:08x}): its plant and valve watchdog started afresh")
        self.peer_epoch = epoch
        self._last_seq = None

    def _decode_best(self) -> None:
        if not self._have_best:
            return
        self._have_best = False
        f = self._best
        seq = f[5]
        self._last_echo = f[7]
        t_s = f[6] * 1e-9
        status = self.status_bits
        faults = self._faults
        cal = self._cal_terms
        j = 9  # the first axis's fields in ``f``
        for k, s in enumerate(self._samples):
            pos, ph, pr, st = f[j], f[j + 1], f[j + 2], f[j + 3]
            j += 4
            off_m, res_m, zero, pa_per_count = cal[k]
            s.seq = seq
            s.t_s = t_s
            s.position_counts = pos
            s.p_head_counts = ph
            s.p_rod_counts = pr
            s.position_m = off_m + pos * res_m
            s.p_head_Pa = (ph - zero) * pa_per_count
            s.p_rod_Pa = (pr - zero) * pa_per_count
            s.position_valid = (st & _ST_POSITION_VALID) != 0
            s.p_head_valid = (st & _ST_P_HEAD_VALID) != 0
            s.p_rod_valid = (st & _ST_P_ROD_VALID) != 0
            s.valve_failsafe = (st & _ST_VALVE_FAILSAFE) != 0
            status[k] = st
            faults[k] = _PLANT_TEXT[st & _PLANT_BITS]

    def _decode_truth(self, buf: bytearray, n: int) -> None:
        truth = self._truth
        assert truth is not None
        if decode_truth(buf, n, truth) < 0:
            self.counters["rx_bad"] += 1

    def _wait(self, done: Callable[[], bool], what: str) -> None:
        """Drain until ``done()`` or the time-out; raises ``HalLinkError`` on time-out."""
        sock = self._sock
        assert sock is not None
        deadline = time.monotonic() + self.timeout_s
        self._drain()
        while not done():
            left = deadline - time.monotonic()
            if left <= 0:
                raise HalLinkError(f"emulator at {self.host}:{self.port}: no {what} within "
                                   f"{self.timeout_s * 1e3:.0f} ms")
            readable, _, _ = select.select([sock], [], [], left)
            if not self._drain() and readable:
                self._probe()  # readable, yet FIONREAD saw nothing: an empty datagram, or an error

    def _control(self, cmd: str, **fields: Any) -> dict[str, Any]:
        """One control request/reply (off the tick). Raises ``HalLinkError`` (time-out) or ``HalError``."""
        sock = self._sock
        if sock is None:
            raise hal.HalStateError("emulator backend is not open")
        rid = next(self._ids)
        try:
            sock.send(wire.pack_control({"id": rid, "cmd": cmd, **fields}))
        except OSError as err:
            raise HalLinkError(f"emulator link error: {err}") from None
        self._wait(lambda: rid in self._replies, f"reply to {cmd!r}")
        reply = self._replies.pop(rid)
        if not reply.get("ok"):
            raise hal.HalError(f"emulator refused {cmd!r}: {reply.get('error')}")
        return reply

    # -- the tick ----------------------------------------------------------------------------------
    def read(self) -> Sequence[SensorSample]:
        if not self.is_open:
            self._require_open()
        self._drain()
        if (not self._have_best and self._tick is None and not self.lockstep
                and time.monotonic() - self._last_rx_s > self._overdue_s):
            self._probe()  # a frame overdue: what FIONREAD cannot tell (an empty datagram, an error)
        if self._restart_text:
            text, self._restart_text = self._restart_text, ""
            raise HalLinkError(text)
        if self._have_best:
            self._decode_best()
        elif not self.lockstep and time.monotonic() - self._last_rx_s > self.timeout_s:
            raise HalLinkError(f"emulator at {self.host}:{self.port}: no SENSOR frame for "
                               f"{(time.monotonic() - self._last_rx_s) * 1e3:.0f} ms "
                               f"(time-out {self.timeout_s * 1e3:.0f} ms)")
        return self._samples

    def write(self, commands: Sequence[ValveCommand]) -> None:
        if not self.is_open:
            self._require_open()
        if len(commands) != len(self.axes):
            raise HalConfigError(f"emulator backend: {len(commands)} commands for {len(self.axes)} axes")
        cw = self._cw
        for k, c in enumerate(commands):
            cw.axis(k, c.current_A, c.enable)
        self._send_command(0)
        if self.lockstep:
            seq = self._cmd_seq
            try:
                self._wait(lambda: self._have_best and self._best_echo() == seq, "lockstep reply")
            except HalLinkError:
                self.counters["lockstep_timeouts"] += 1
                raise
            self._decode_best()

    def _best_echo(self) -> int:
        return self._best[7]

    def _send_command(self, hflags: int) -> None:
        self._cmd_seq = (self._cmd_seq + 1) & wire.U32_MASK
        view = self._cw.head(self._cmd_seq, time.monotonic_ns(), hflags)
        tick = self._tick
        try:
            if tick is not None:
                tick.send()  # the COMMAND writer's buffer, just packed; the GIL held
            else:
                sock = self._sock
                assert sock is not None
                sock.send(view)
        except OSError as err:
            raise self._link_error(err) from None

    def safe(self) -> None:
        """Zero current, enable cleared. Lockstep: latched without advancing time. Never raises."""
        if self._sock is None:
            return
        cw = self._cw
        for k in range(len(self.axes)):
            cw.axis(k, 0.0, False)
        try:
            self._send_command(wire.CHF_LATCH_ONLY)
        except hal.HalError:
            pass

    def close(self) -> None:
        if self._sock is not None:
            self.safe()
            if self._truth is not None:
                try:
                    self._sock.send(wire.pack_control({"id": 0, "cmd": "unsubscribe_truth"}))
                except OSError:
                    pass
            self._drop_socket()
        self.is_open = False
        self._closed = True
        self._release()

    def calibration(self, axis: str) -> AxisCalibration:
        try:
            return self._cal[self.axes.index(axis)]
        except ValueError:
            raise HalConfigError(f"emulator backend: unknown axis {axis!r}") from None

    # -- experiments ---------------------------------------------------------------------------------
    def subscribe_truth(self) -> tuple[TruthSample, ...]:
        """Ask for TRUTH frames every tick; the returned objects update on ``read()``."""
        self._require_open()
        if self._truth is None:
            self._truth = tuple(TruthSample(axis=ax) for ax in self.axes)
            self._control("subscribe_truth")
            self._drain()
        return self._truth

    def truth(self) -> tuple[TruthSample, ...]:
        return self.subscribe_truth()

    def plant_faults(self) -> Sequence[str]:
        return self._faults

    def status(self) -> dict[str, Any]:
        """The emulator's status reply (plant, counters such as ``watchdog_trips``)."""
        return self._control("status")

    def control(self, cmd: str, **fields: Any) -> dict[str, Any]:
        """Send a control request (fault injection, status) over this backend's socket (tests)."""
        self._require_open()
        return self._control(cmd, **fields)


hal.register("emulator", EmulatorBackend)
