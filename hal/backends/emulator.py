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

import dataclasses
import itertools
import select
import socket
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any, ClassVar

import hal
from hal import wire
from hal.calibration import AxisCalibration
from hal.errors import HalConfigError, HalLinkError, HalOpenError
from hal.sample import SensorSample, ValveCommand
from hal.truth import TruthSample, decode_truth

DEFAULT_PORT = 47100
_OPTIONS = frozenset({"host", "port", "lockstep", "timeout_ms", "calibration"})
_CAL_FIELDS = frozenset(f.name for f in dataclasses.fields(AxisCalibration))


_STUCK, _SUPPLY, _STUCK_SUPPLY = "valve spool stuck", "supply pressure lost", "valve spool stuck; supply pressure lost"


class EmulatorBackend(hal.HalBackend):
    name: ClassVar[str] = "emulator"

    @classmethod
    def spawns_for(cls, options: Mapping[str, Any]) -> bool:
        return "host" not in options and "port" not in options

    def __init__(self, axes: Sequence[str], options: Mapping[str, Any], sample_period_s: float) -> None:
        super().__init__(axes, options, sample_period_s)
        unknown = set(self.options) - _OPTIONS
        if unknown:
            raise HalConfigError(f"emulator backend: unknown option(s) {sorted(unknown)}; known: {sorted(_OPTIONS)}")
        o = self.options
        self.host = str(o.get("host", "127.0.0.1"))
        self.port = int(o.get("port", DEFAULT_PORT))
        # Per instance: the same class talks to a real-time or a lockstep emulator.
        self.lockstep = bool(o.get("lockstep", False))
        self.timeout_s = float(o.get("timeout_ms", 100.0)) * 1e-3
        if self.timeout_s <= 0:
            raise HalConfigError("emulator backend: timeout_ms must be > 0")
        self._cal = self._calibrations(o.get("calibration"))
        n = len(self.axes)
        self._sock: socket.socket | None = None
        self._samples = tuple(SensorSample(axis=ax) for ax in self.axes)
        self._truth: tuple[TruthSample, ...] | None = None
        self._cw = wire.CommandWriter(n)
        self._sensor_size = wire.sensor_size(n)
        # Two receive buffers: the newest SENSOR frame is kept in ``_best``, the socket reads into ``_rx``.
        self._rx = bytearray(wire.MAX_DATAGRAM)
        self._best = bytearray(wire.MAX_DATAGRAM)
        self._have_best = False
        self._last_seq: int | None = None
        self._last_echo = 0
        self._cmd_seq = 0
        self._last_rx_s = 0.0
        self._replies: dict[int, dict[str, Any]] = {}
        self._ids = itertools.count(1)
        self.counters = {"rx_bad": 0, "rx_stale": 0, "frames": 0, "lockstep_timeouts": 0}
        self.remote_info: dict[str, Any] = {}
        #: Raw ``hal.wire`` ST_* bits of each axis in the newest decoded frame (stuck, supply lost, ...).
        self.status_bits = [0] * n
        self._faults = [""] * n

    def _calibrations(self, spec: Any) -> tuple[AxisCalibration, ...]:
        if spec is None:
            return tuple(AxisCalibration() for _ in self.axes)
        if not isinstance(spec, Mapping):
            raise HalConfigError("emulator backend: calibration must be a mapping")
        per_axis = bool(spec) and set(spec) <= set(self.axes) and all(isinstance(v, Mapping) for v in spec.values())
        cals = []
        for ax in self.axes:
            fields = spec.get(ax, {}) if per_axis else spec
            bad = set(fields) - _CAL_FIELDS
            if bad:
                raise HalConfigError(f"emulator backend: calibration of {ax!r}: unknown field(s) {sorted(bad)}")
            try:
                cals.append(AxisCalibration(**fields))
            except TypeError as err:
                raise HalConfigError(f"emulator backend: calibration of {ax!r}: {err}") from None
        return tuple(cals)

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
        try:
            info = self._control("info")
        except HalLinkError as err:
            self._drop_socket()
            raise HalOpenError(f"emulator backend: no emulator at {self.host}:{self.port} ({err})") from None
        self.remote_info = info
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
        s.send(wire.pack_hello(0, time.monotonic_ns(), len(self.axes)))
        try:
            self._wait(lambda: self._have_best, "first SENSOR frame")
        except HalLinkError as err:
            self._drop_socket()
            raise HalOpenError(f"emulator backend: {err}") from None
        self._decode_best()
        self.is_open = True

    def _drop_socket(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    # -- receive -----------------------------------------------------------------------------------
    def _drain(self) -> None:
        """Take every waiting datagram; keep the newest SENSOR frame, apply TRUTH, stash replies."""
        sock = self._sock
        assert sock is not None
        rx = self._rx
        while True:
            try:
                n = sock.recv_into(rx)
            except (BlockingIOError, InterruptedError):
                return
            except ConnectionRefusedError:
                raise HalLinkError(f"emulator at {self.host}:{self.port} is gone (connection refused)") from None
            except OSError as err:
                raise HalLinkError(f"emulator link error: {err}") from None
            try:
                mtype = wire.validate(rx, n)
            except wire.WireError:
                self.counters["rx_bad"] += 1
                continue
            if mtype == wire.SENSOR:
                if n != self._sensor_size:
                    self.counters["rx_bad"] += 1  # another axis count
                    continue
                seq = wire.SENSOR_HEAD.unpack_from(rx, 0)[5]
                if self._last_seq is not None and not wire.seq_newer(seq, self._last_seq):
                    self.counters["rx_stale"] += 1  # reordered or duplicated: older than what we hold
                    continue
                self._last_seq = seq
                self._rx, self._best = self._best, rx  # swap: no copy
                rx = self._rx
                self._have_best = True
                self._last_rx_s = time.monotonic()
                self.counters["frames"] += 1
            elif mtype == wire.TRUTH:
                if self._truth is not None:
                    self._decode_truth(rx, n)
            elif mtype == wire.CONTROL_REPLY:
                try:
                    reply = wire.unpack_control(rx, n)
                except wire.WireError:
                    self.counters["rx_bad"] += 1
                    continue
                rid = reply.get("id")
                if isinstance(rid, int):
                    self._replies[rid] = reply
            else:
                self.counters["rx_bad"] += 1

    def _decode_best(self) -> None:
        if not self._have_best:
            return
        self._have_best = False
        buf = self._best
        _, _, _, _, flags, seq, t_ns, echo = wire.SENSOR_HEAD.unpack_from(buf, 0)
        self._last_echo = echo
        t_s = t_ns * 1e-9
        status = self.status_bits
        off = wire.SENSOR_HEAD.size
        size = wire.SENSOR_AXIS.size
        unpack = wire.SENSOR_AXIS.unpack_from
        for k, s in enumerate(self._samples):
            pos, ph, pr, st = unpack(buf, off + size * k)
            cal = self._cal[k]
            s.seq = seq
            s.t_s = t_s
            s.position_counts = pos
            s.p_head_counts = ph
            s.p_rod_counts = pr
            s.position_m = cal.position_m(pos)
            s.p_head_Pa = cal.pressure_Pa(ph)
            s.p_rod_Pa = cal.pressure_Pa(pr)
            s.position_valid = bool(st & wire.ST_POSITION_VALID)
            s.p_head_valid = bool(st & wire.ST_P_HEAD_VALID)
            s.p_rod_valid = bool(st & wire.ST_P_ROD_VALID)
            s.valve_failsafe = bool(st & wire.ST_VALVE_FAILSAFE)
            status[k] = st
            bad = st & (wire.ST_VALVE_STUCK | wire.ST_SUPPLY_LOST)
            self._faults[k] = ("" if not bad else _STUCK_SUPPLY if bad == wire.ST_VALVE_STUCK | wire.ST_SUPPLY_LOST
                               else _STUCK if bad == wire.ST_VALVE_STUCK else _SUPPLY)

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
            select.select([sock], [], [], left)
            self._drain()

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
        self._require_open()
        self._drain()
        if self._have_best:
            self._decode_best()
        elif not self.lockstep and time.monotonic() - self._last_rx_s > self.timeout_s:
            raise HalLinkError(f"emulator at {self.host}:{self.port}: no SENSOR frame for "
                               f"{(time.monotonic() - self._last_rx_s) * 1e3:.0f} ms "
                               f"(time-out {self.timeout_s * 1e3:.0f} ms)")
        return self._samples

    def write(self, commands: Sequence[ValveCommand]) -> None:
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
        return wire.SENSOR_HEAD.unpack_from(self._best, 0)[7]

    def _send_command(self, hflags: int) -> None:
        self._cmd_seq = (self._cmd_seq + 1) & wire.U32_MASK
        view = self._cw.head(self._cmd_seq, time.monotonic_ns(), hflags)
        sock = self._sock
        assert sock is not None
        try:
            sock.send(view)
        except ConnectionRefusedError:
            raise HalLinkError(f"emulator at {self.host}:{self.port} is gone (connection refused)") from None
        except OSError as err:
            raise HalLinkError(f"emulator link error: {err}") from None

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
