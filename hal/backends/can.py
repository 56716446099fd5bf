"""The ``can`` HAL backend: the machine's CANopen devices on a python-can bus.

Per axis: a CiA 408 valve amplifier (RPDO1 control word + setpoint, TPDO1 status word + spool
actual value), a CiA 406 magnetostrictive position sensor and two CiA 404 pressure transmitters
(TPDO1 each). The bus is any python-can interface (``socketcan`` on the machine, ``socketcand`` to
reach the emulator's CAN face over TCP, ``virtual`` inside one process); the options are in
``hal/canopen/options.py`` and ``config/hardware.example.toml``.

Start-up (``open()``): NMT pre-operational, the SDO plan of every device (``hal/canopen/startup.py``:
identity, PDO mapping, cycle, heartbeats, the valve's RPDO time-out and heartbeat consumer), NMT
start, one SYNC, and the first valid TPDO of every device. No RPDO and no heartbeat of ours goes out
before the first ``write()``: both of the valve's watchdogs start on the first one they see, so a
daemon that opens the HAL and then takes a while to start its loop does not trip them.

Each tick (``write()``): close the answer window of the previous SYNC (supervision), RPDO1 to every
valve (0x6040 control word: ACTIVE when the command is enabled, HOLD or DISABLED otherwise; 0x6300
setpoint, 16384 = rated current), our heartbeat when due, then the SYNC. The valves' RPDOs are
synchronous: they act at that SYNC, and the sensors sample at that SYNC (CiA 301 synchronous PDOs).
``read()`` takes every frame waiting, without blocking, decodes into the preallocated samples and
evaluates the supervision.

Time and delay. Real time: a sample is stamped with the monotonic time of the SYNC it answers,
and it is read at the next tick, so the command computed from it acts at the next SYNC: one sample
period from measurement to actuation, as on the machine. Lockstep (``lockstep = true``, the
emulator's CAN face in lockstep): each SYNC advances the plant by one period, the devices sample at
the SYNC and the valve acts on the setpoint received before it; ``write()`` waits for the SYNC's
TPDOs, and samples carry simulated time (SYNC index x period). The command computed from the sample
of SYNC k therefore acts over [t(k+1), t(k+2)]: exactly one sample period more than the ``emulator``
backend in lockstep (which applies a command over the period that starts at its sample), and the
same as on the machine.

Faults. A device fault (heartbeat lost, NMT state, EMCY, stale TPDO, malformed frames, valve in a
fault state or not ACTIVE in time) sets ``device_fault`` of its axis to a fixed text, a burst of CAN
error frames (``bus_error_limit`` within ``bad_frame_window_ms``) that of every axis; a new fault
is also delivered as a new sample (``seq`` + 1) so a reader that judges only fresh samples sees it.
A device that reboots (its boot-up message, 0x700 + id with 0x00) faults its axis ("rebooted") and
is configured again from the tick, one SDO request per ``read()`` (``hal/canopen/reconfigure.py``:
the start-up plan again, and the values read at start-up must read the same, else it stays
faulted); then NMT start and fresh supervision, after which a ``reset`` brings the axis back.
``counters``: ``device_restarts``, ``device_reconfigured``. Bus-off, a silent bus (real time: no
frame for ``bus_silent_ms`` after a SYNC of ours; lockstep: a SYNC that no device answered within
``lockstep_timeout_ms``) and failing transmissions raise ``HalLinkError``. Bounds: see
``hal/canopen/supervision.py``.
"""

from __future__ import annotations

import logging
import math
import struct
import time
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import can

import hal
from hal.calibration import AxisCalibration
from hal.canopen import cia408, pdo, startup
from hal.canopen import options as canopts
from hal.canopen import protocol as P
from hal.canopen.cia408 import ValveState
from hal.canopen.options import CanConfig, DeviceSpec
from hal.canopen.reconfigure import Reconfigure, start_frame
from hal.canopen.sdo import PumpedSdoClient
from hal.canopen.supervision import DeviceWatch
from hal.errors import HalConfigError, HalLinkError, HalOpenError
from hal.sample import SensorSample, ValveCommand
from hal.truth import TruthFeed, TruthSample

_EMCY = struct.Struct("<HB5s")
_NO_DATA = b""

# Dispatch kinds (small ints: one dict lookup per received frame).
_K_POSITION, _K_PRESSURE, _K_VALVE, _K_EMCY, _K_HEARTBEAT, _K_SDO = range(6)


class CanBackend(hal.HalBackend):
    name: ClassVar[str] = "can"

    @classmethod
    def spawns_for(cls, options: Mapping[str, Any]) -> bool:
        """No bus named at all (interface, channel or endpoint): the run is on the emulator's CAN face."""
        return not {"interface", "channel", "host", "port"} & set(options)

    def __init__(self, axes: Sequence[str], options: Mapping[str, Any], sample_period_s: float) -> None:
        super().__init__(axes, options, sample_period_s)
        self.cfg: CanConfig = self.parse_options(self.axes, self.options, self.sample_period_s)
        o = self.cfg.options
        self.lockstep = o.lockstep
        #: The bus this backend drives; a second daemon must not share it (``daemon/runtime/instance_lock.py``).
        self.endpoint = f"can:{o.interface}:{o.channel}" + (f"@{o.host}:{o.port}" if o.host is not None else "")
        n = len(self.axes)
        self.devices: tuple[DeviceSpec, ...] = self.cfg.devices
        self._valve = tuple(self.cfg.device(ax, "valve") for ax in self.axes)
        self._samples = tuple(SensorSample(axis=ax) for ax in self.axes)
        self._cal = self.cfg.calibrations
        self._pa_per_count = self.cfg.pressure_Pa_per_count
        self._real32_unit_Pa = tuple(self._unit_Pa(ax) for ax in self.axes)
        self._inactive = self.cfg.inactive_state
        # Valve state per axis, from its status TPDO (or SDO at start-up).
        self.valve_statusword = [0] * n
        self.valve_actual = [0] * n  # 0x6301.01
        self._rated_A = [0.0] * n
        self._velocity_step = [1e-5] * n  # m/s per 0x6030 count (0x6005.02, um/s)
        self._enabled = [False] * n
        self._enable_since = [0.0] * n
        self._reset_pending = [False] * n
        self._truth_feed: TruthFeed | None = None
        #: the 0x6030 speed value of each axis (m/s) when the position TPDO maps it, else NaN.
        self.velocity_m_per_s = [float("nan")] * n
        # Preallocated frames: one RPDO per valve, the SYNC, our heartbeat.
        self._rpdo_msgs = tuple(self._rpdo_frame(v) for v in self._valve)
        self._rpdo_struct = pdo.valve_rpdo_layout().struct
        self._sync_msg = can.Message(arbitration_id=P.SYNC_COB_ID, data=_NO_DATA, is_extended_id=False)
        self._hb_msg = can.Message(arbitration_id=P.HEARTBEAT_BASE + o.master_node_id,
                                   data=bytes([P.STATE_OPERATIONAL]), is_extended_id=False)
        self._hb_period_s = o.heartbeat_ms * 1e-3
        self._next_hb_s = 0.0
        # Supervision.
        stale_cycles = canopts.pdo_timeout_cycles(o, self.sample_period_s)
        self.watches = tuple(DeviceWatch(d, o.heartbeat_timeout_ms * 1e-3, stale_cycles, o.pdo_timeout_ms * 1e-3,
                                         o.bad_frame_limit, o.bad_frame_window_ms * 1e-3) for d in self.devices)
        self._axis_watches = tuple(tuple(w for w in self.watches if w.axis_index == k) for k in range(n))
        self._sync_watches = tuple(w for w in self.watches if w.sync_every)
        self._every_sync_watches = tuple(w for w in self.watches if w.sync_every == 1)
        self._valve_texts = tuple(self._valve_fault_texts(v) for v in self._valve)
        self._handlers: dict[int, tuple[int, int]] = {}
        for i, d in enumerate(self.devices):
            kind = {"valve": _K_VALVE, "position": _K_POSITION}.get(d.role, _K_PRESSURE)
            self._handlers[d.tpdo_cob_id] = (kind, i)
            self._handlers[d.emcy_cob_id] = (_K_EMCY, i)
            self._handlers[d.heartbeat_cob_id] = (_K_HEARTBEAT, i)
            self._handlers[P.SDO_TX_BASE + d.node_id] = (_K_SDO, i)
        self._bus: can.BusABC | None = None
        self._sdo: dict[int, PumpedSdoClient] = {}
        self.sync_index = -1
        self._sync_t_s = 0.0
        self._last_rx_s = 0.0
        # Time of the first SYNC sent since the last frame received (-1: none): silence is judged against
        # our own SYNCs, so a pause of this process (no SYNC, hence no TPDO) is never taken for a dead bus.
        self._unanswered_since_s = -1.0
        self._running = False
        self._bus_off = False
        self._bus_errors_in_window = 0
        self._bus_error_window_start_s = 0.0
        self._bus_error_limit = o.bus_error_limit
        self._bus_error_window_s = o.bad_frame_window_ms * 1e-3
        self.TEXT_BUS_ERRORS = (f"CAN bus errors: {o.bus_error_limit} error frames within "
                                f"{o.bad_frame_window_ms:.0f} ms (wiring, termination, a node at the wrong bit rate)")
        self._bus_errors = False
        self._lockstep_silent = False  # a lockstep wait after a SYNC got no frame at all
        self._send_failures = 0
        self._silent_s = o.bus_silent_ms * 1e-3
        self.startup_results: dict[str, dict[str, int | float]] = {}
        self.counters = {"frames": 0, "foreign": 0, "bad": 0, "error_frames": 0, "send_failures": 0,
                         "syncs": 0, "lockstep_timeouts": 0, "remote": 0, "device_restarts": 0,
                         "device_reconfigured": 0}
        # A device that reboots while we run is configured again from the tick (hal/canopen/reconfigure.py).
        self._plans: list[list[startup.SdoStep]] = [[] for _ in self.devices]
        self._reconfig: list[Reconfigure | None] = [None] * len(self.devices)
        self._reconfiguring = 0

    @classmethod
    def parse_options(cls, axes: Sequence[str], options: Mapping[str, Any], sample_period_s: float) -> CanConfig:
        """``hal/canopen/options.py``: fields, node ids, COB-IDs, scaling, bus load (``HalOptionsError``)."""
        return canopts.resolve(options, tuple(axes), float(sample_period_s))

    # -- construction helpers ----------------------------------------------------------------------
    def _unit_Pa(self, axis: str) -> float:
        return canopts.PRESSURE_UNITS[self.cfg.axis_options(axis).p_head.unit][1]

    @staticmethod
    def _valve_fault_texts(v: DeviceSpec) -> dict[str, str]:
        texts = {s.name: f"{v.label}: in {s.name} (its fault reaction; see its EMCY)" for s in cia408.FAULT_STATES}
        texts["not_active"] = f"{v.label}: did not reach ACTIVE after enable"
        return texts

    @property
    def load(self):
        """The worst-case and best-case bus load of this configuration (``hal.canopen.busload``)."""
        return self.cfg.load

    # -- lifecycle -------------------------------------------------------------------------------
    def open(self) -> None:
        if not self._should_open():
            return
        o = self.cfg.options
        kwargs: dict[str, Any] = dict(o.bus_kwargs)
        if o.host is not None:
            kwargs.setdefault("host", o.host)
        if o.port is not None:
            kwargs.setdefault("port", o.port)
        if o.interface == "socketcand":
            kwargs.setdefault("tcp_tune", True)  # TCP_NODELAY: no Nagle delay on 1 ms frames
            # python-can warns whenever a TCP segment ends inside a frame (normal TCP); from the tick.
            logging.getLogger("can.interfaces.socketcand.socketcand").setLevel(logging.ERROR)
        try:
            self._bus = can.Bus(interface=o.interface, channel=o.channel, bitrate=o.bitrate, **kwargs)
        except (can.CanError, OSError, ValueError, TypeError, ImportError) as err:
            raise HalOpenError(f"can backend: cannot open {o.interface} bus {o.channel!r}: {err}") from None
        try:
            self._start_devices()
        except BaseException:
            self._shutdown_bus()
            raise
        self.is_open = True

    def _start_devices(self) -> None:
        o = self.cfg.options
        now = time.monotonic()
        for w in self.watches:
            w.reset(now)
        self._last_rx_s = now
        self._unanswered_since_s = -1.0
        timeout_s = o.sdo_timeout_ms * 1e-3
        for d in self.devices:
            self._nmt(P.NMT_PRE_OPERATIONAL, d.node_id)
        for i, d in enumerate(self.devices):
            sdo = PumpedSdoClient(self._bus, d.node_id, self._pump, timeout_s)  # type: ignore[arg-type]
            self._sdo[d.node_id] = sdo
            steps = startup.plan(d, self.cfg)
            if d.role == "valve":
                steps.append(startup.SdoStep(startup.READ, 0x6041, 0, "H", what="status word", key="statusword"))
            results = startup.run(sdo, steps, d.label)
            startup.check_identity(d, results)
            self._check_device(d, results)
            self.startup_results[d.label] = results
            self._plans[i] = steps
        for d in self.devices:
            self._nmt(P.NMT_START, d.node_id)
        self._running = True
        self._wait_first_pdos()

    @staticmethod
    def _rpdo_frame(valve: DeviceSpec) -> can.Message:
        # options.resolve gives every valve its RPDO (as startup.py relies on too)
        assert valve.rpdo is not None and valve.rpdo_cob_id is not None
        return can.Message(arbitration_id=valve.rpdo_cob_id, data=bytearray(valve.rpdo.dlc), is_extended_id=False)

    def _check_device(self, d: DeviceSpec, results: dict[str, int | float]) -> None:
        k = self.axes.index(d.axis)
        base = f"hal.options.axes.{d.axis}.{d.role}"
        if d.role == "valve":
            want_mA = self.cfg.axis_options(d.axis).valve.rated_current_mA
            have_uA = results.get("rated_current_uA")
            if want_mA is not None and have_uA is not None and abs(have_uA * 1e-3 - want_mA) > 1e-3 * want_mA:
                raise HalOpenError(f"{d.label}: rated current {have_uA * 1e-3:g} mA (0x2001) but {base}."
                                   f"rated_current_mA = {want_mA:g}")
            if want_mA is not None:
                self._rated_A[k] = want_mA / 1e3
            elif have_uA is not None:
                self._rated_A[k] = float(have_uA) / 1e6
            else:
                raise HalOpenError(f"{d.label}: the valve does not report its rated current (0x2001); "
                                   f"set {base}.rated_current_mA")
            self.valve_statusword[k] = int(results.get("statusword", 0))
        elif d.role == "position":
            step_nm = int(results["position_step_nm"])
            want_nm = self._cal[k].position_resolution_m * 1e9
            if abs(step_nm - want_nm) > 1e-6 * want_nm:
                raise HalOpenError(f"{d.label}: measuring step 0x6005.01 = {step_nm} nm but {base}.resolution_m "
                                   f"= {self._cal[k].position_resolution_m:g} m")
            if "velocity_step_um_per_s" in results:
                self._velocity_step[k] = float(results["velocity_step_um_per_s"]) * 1e-6

    def _wait_first_pdos(self) -> None:
        """SYNCs until every device has sent a TPDO (lockstep: normally the first SYNC is enough)."""
        o = self.cfg.options
        deadline = time.monotonic() + o.startup_timeout_ms * 1e-3
        period = self.sample_period_s
        while True:
            self._send_sync()
            window_end = time.monotonic() + (o.lockstep_timeout_ms * 1e-3 if self.lockstep else period)
            while not self._all_first_pdos():
                left = min(window_end, deadline) - time.monotonic()
                if left <= 0:
                    break
                self._pump(left)
            if self._all_first_pdos():
                break
            if time.monotonic() >= deadline:
                missing = [w.spec.label for w in self.watches if w.pdo_count == 0 and w.role != "valve"]
                raise HalOpenError(f"can backend: no TPDO within {o.startup_timeout_ms:.0f} ms after NMT start "
                                   f"from {', '.join(missing)}")
        self._drain()

    def _all_first_pdos(self) -> bool:
        for w in self.watches:
            if w.pdo_count == 0 and w.role != "valve":  # the valve's status TPDO comes every n-th SYNC
                return False
        return True

    def _nmt(self, command: int, node_id: int) -> None:
        self._send(can.Message(arbitration_id=P.NMT_COB_ID, data=bytes([command, node_id]), is_extended_id=False))

    def _shutdown_bus(self) -> None:
        bus, self._bus = self._bus, None
        if bus is not None:
            try:
                bus.shutdown()
            except (can.CanError, OSError):
                pass

    # -- transmit ----------------------------------------------------------------------------------
    def _send(self, msg: can.Message) -> None:
        bus = self._bus
        if bus is None:
            raise HalLinkError("can backend: bus is closed")
        try:
            bus.send(msg)
        except can.CanError as err:
            self._send_failures += 1
            self.counters["send_failures"] += 1
            if self._send_failures >= self.cfg.options.send_failure_limit:
                raise HalLinkError(f"CAN transmit failing ({self._send_failures} in a row, last: {err}): "
                                   "bus-off, no other node acknowledging, or the adapter is gone") from None
            return
        except OSError as err:
            raise HalLinkError(f"CAN link lost: {err}") from None
        self._send_failures = 0

    def _send_sync(self) -> None:
        self.sync_index += 1
        self.counters["syncs"] += 1
        self._send(self._sync_msg)
        now = time.monotonic()
        if self._unanswered_since_s < 0.0:
            self._unanswered_since_s = now
        self._sync_t_s = self.sync_index * self.sample_period_s if self.lockstep else now

    # -- receive -----------------------------------------------------------------------------------
    def _pump(self, timeout_s: float) -> None:
        """Receive and dispatch one frame, waiting at most ``timeout_s`` (start-up, lockstep wait)."""
        bus = self._bus
        assert bus is not None
        try:
            msg = bus.recv(timeout_s)
        except (can.CanError, OSError) as err:
            raise HalLinkError(f"CAN receive failed: {err}") from None
        if msg is not None:
            self._dispatch(msg)

    def _drain(self) -> None:
        bus = self._bus
        assert bus is not None
        recv = bus.recv
        dispatch = self._dispatch
        try:
            msg = recv(0.0)
            while msg is not None:
                dispatch(msg)
                msg = recv(0.0)
        except (can.CanError, OSError) as err:
            raise HalLinkError(f"CAN receive failed: {err}") from None

    def _dispatch(self, msg: can.Message) -> None:
        now = time.monotonic()
        self._last_rx_s = now
        self._unanswered_since_s = -1.0
        self.counters["frames"] += 1
        if msg.is_error_frame:
            self._on_error_frame(msg)
            return
        if msg.is_remote_frame or msg.is_extended_id:
            self.counters["remote" if msg.is_remote_frame else "foreign"] += 1
            return
        h = self._handlers.get(msg.arbitration_id)
        if h is None:
            self.counters["foreign"] += 1
            return
        kind, i = h
        data = msg.data
        if kind == _K_POSITION:
            self._on_position(i, data, now)
        elif kind == _K_PRESSURE:
            self._on_pressure(i, data, now)
        elif kind == _K_VALVE:
            self._on_valve(i, data, now)
        elif kind == _K_HEARTBEAT:
            if len(data) != 1:
                self._bad(i, now)
                return
            state = data[0] & 0x7F
            self.watches[i].on_heartbeat(state, now, self._running)
            if state == P.STATE_BOOTUP and self._running:
                self._on_bootup(i)
        elif kind == _K_EMCY:
            if len(data) != 8:
                self._bad(i, now)
                return
            code, register, _ = _EMCY.unpack_from(data)
            self.watches[i].on_emcy(code, register)
        else:
            job = self._reconfig[i]
            if job is not None:
                job.on_response(data)
                return
            sdo = self._sdo.get(self.devices[i].node_id)
            if sdo is not None and not self._running_tick:
                sdo.on_response(msg.arbitration_id, data, msg.timestamp)

    _running_tick = False  # True once the tick runs: SDO responses are no longer expected

    def _bad(self, i: int, now: float) -> None:
        self.counters["bad"] += 1
        self.watches[i].on_bad_frame(now)

    def _on_error_frame(self, msg: can.Message) -> None:
        """SocketCAN error frame (class in the id): bus-off is a lost link; a burst of others a fault."""
        self.counters["error_frames"] += 1
        if msg.arbitration_id & P.CAN_ERR_BUSOFF:
            self._bus_off = True
            return
        now = time.monotonic()
        if now - self._bus_error_window_start_s > self._bus_error_window_s:
            self._bus_error_window_start_s = now
            self._bus_errors_in_window = 0
        self._bus_errors_in_window += 1
        if self._bus_errors_in_window >= self._bus_error_limit:
            self._bus_errors = True

    def _on_position(self, i: int, data: bytearray, now: float) -> None:
        d = self.devices[i]
        layout = d.tpdo
        if len(data) != layout.dlc:
            self._bad(i, now)
            return
        values = layout.struct.unpack_from(data)
        k = d.axis_index
        s = self._samples[k]
        counts = values[0]
        area = values[-1]
        s.position_counts = counts
        s.position_m = self._cal[k].position_m(counts)
        s.position_valid = not area & pdo.AREA_OUT_OF_RANGE
        if len(values) == 3:
            self.velocity_m_per_s[k] = values[1] * self._velocity_step[k]
        s.seq += 1
        s.t_s = self._sync_t_s if d.sync_every else now
        self.watches[i].on_pdo(self.sync_index, now)

    def _on_pressure(self, i: int, data: bytearray, now: float) -> None:
        d = self.devices[i]
        layout = d.tpdo
        if len(data) != layout.dlc:
            self._bad(i, now)
            return
        pv, status = layout.struct.unpack_from(data)
        k = d.axis_index
        s = self._samples[k]
        if isinstance(pv, float):  # REAL32 in the device's unit
            p_Pa = pv * self._real32_unit_Pa[k]
            counts = round(p_Pa / self._pa_per_count[k]) if math.isfinite(p_Pa) else 0
        else:
            counts = pv
            p_Pa = self._cal[k].pressure_Pa(counts)
        valid = not status & pdo.AI_STATUS_BAD
        if d.role == "p_head":
            s.p_head_counts, s.p_head_Pa, s.p_head_valid = counts, p_Pa, valid
        else:
            s.p_rod_counts, s.p_rod_Pa, s.p_rod_valid = counts, p_Pa, valid
        self.watches[i].on_pdo(self.sync_index, now)

    def _on_valve(self, i: int, data: bytearray, now: float) -> None:
        d = self.devices[i]
        if len(data) != d.tpdo.dlc:
            self._bad(i, now)
            return
        sw, actual = d.tpdo.struct.unpack_from(data)
        k = d.axis_index
        self.valve_statusword[k] = sw
        self.valve_actual[k] = actual
        self.watches[i].on_pdo(self.sync_index, now)

    # -- a device rebooted ---------------------------------------------------------------------------
    def _on_bootup(self, i: int) -> None:
        """Boot-up message of device ``i`` while the tick runs: it restarted and lost its configuration.
        Its watch latched the fault ("rebooted"), so its axis faults; configure it again from the
        tick (``_step_reconfig``) so that a ``reset`` can bring the axis back."""
        d = self.devices[i]
        self.counters["device_restarts"] += 1
        if self._reconfig[i] is None:
            self._reconfiguring += 1
        self._reconfig[i] = Reconfigure(d.label, d.node_id, self._plans[i], self.startup_results.get(d.label, {}),
                                        self.cfg.options.sdo_timeout_ms * 1e-3)

    def _step_reconfig(self, now: float) -> None:
        for i, job in enumerate(self._reconfig):
            if job is None:
                continue
            req = job.step(now)
            if req is not None:
                self._send(can.Message(arbitration_id=P.SDO_RX_BASE + job.node_id, data=req, is_extended_id=False))
            elif job.done:
                self._send(can.Message(arbitration_id=P.NMT_COB_ID, data=start_frame(job.node_id),
                                       is_extended_id=False))
                w = self.watches[i]
                w.reset(now)  # supervision afresh, the latched "rebooted" with it
                w.rx_sync = self.sync_index  # its TPDOs are due from the next SYNC on, not since open()
                self._reconfig[i] = None
                self._reconfiguring -= 1
                self.counters["device_reconfigured"] += 1
            elif job.failed:
                # Stays faulted with the reason; the next boot-up message tries again.
                self.watches[i].nmt_bad = f"{job.label}: rebooted; configuring it again failed: {job.error}"
                self._reconfig[i] = None
                self._reconfiguring -= 1

    # -- the tick ----------------------------------------------------------------------------------
    def _now(self) -> float:
        return self._sync_t_s if self.lockstep else time.monotonic()

    def read(self) -> Sequence[SensorSample]:
        self._require_open()
        self._drain()
        if self._reconfiguring:
            self._step_reconfig(time.monotonic())
        self._supervise(time.monotonic())
        return self._samples

    def _supervise(self, now: float) -> None:
        if self._bus_off:
            raise HalLinkError("CAN controller bus-off (error frame): no frame can be sent or received")
        if self.lockstep:
            # Lockstep: wall time between ticks is the client's (it may pause); silence is a SYNC that no
            # device answered at all within lockstep_timeout_ms.
            if self._lockstep_silent:
                raise HalLinkError(f"CAN bus silent: no TPDO from any device within "
                                   f"{self.cfg.options.lockstep_timeout_ms:.0f} ms after SYNC {self.sync_index}: "
                                   "cable, power, adapter or the emulator")
        elif self._unanswered_since_s >= 0.0 and now - self._unanswered_since_s > self._silent_s:
            raise HalLinkError(f"CAN bus silent: no frame from any device for "
                               f"{(now - self._unanswered_since_s) * 1e3:.0f} ms after our SYNC "
                               f"(limit {self._silent_s * 1e3:.0f} ms): cable, power or adapter")
        t_clock = self._now()
        samples = self._samples
        if self._bus_errors and now - self._bus_error_window_start_s > self._bus_error_window_s:
            self._bus_errors = False  # a whole window without the burst
        bus_fault = self.TEXT_BUS_ERRORS if self._bus_errors else ""
        for k, watches in enumerate(self._axis_watches):
            fault = bus_fault or self._valve_condition(k, t_clock)
            for w in watches:
                f = w.evaluate(now)
                if f and not fault:
                    fault = f
                if w.stale:
                    s = samples[k]
                    if w.role == "position":
                        s.position_valid = False
                    elif w.role == "p_head":
                        s.p_head_valid = False
                    elif w.role == "p_rod":
                        s.p_rod_valid = False
            s = samples[k]
            if fault and not s.device_fault:
                s.seq += 1  # deliver a new fault as a new sample
            s.device_fault = fault
            s.valve_failsafe = cia408.is_fault(self.valve_statusword[k])

    def _valve_condition(self, k: int, t_clock: float) -> str:
        sw = self.valve_statusword[k]
        state = cia408.state_of(sw)
        if state in cia408.FAULT_STATES:
            return self._valve_texts[k][state.name]
        if (self._enabled[k] and state != ValveState.ACTIVE
                and t_clock - self._enable_since[k] > self.cfg.options.activate_timeout_ms * 1e-3):
            return self._valve_texts[k]["not_active"]
        return ""

    def write(self, commands: Sequence[ValveCommand]) -> None:
        self._require_open()
        if len(commands) != len(self.axes):
            raise HalConfigError(f"can backend: {len(commands)} commands for {len(self.axes)} axes")
        self._running_tick = True
        if not self.lockstep and self.sync_index >= 0:
            for w in self._sync_watches:
                w.on_window_closed(self.sync_index)
        t_clock = self._now()
        pack = self._rpdo_struct.pack_into
        for k, c in enumerate(commands):
            enable = c.enable
            if enable and not self._enabled[k]:
                self._enable_since[k] = t_clock
                # Rising edge of enable on a faulted valve: one fault reset (R rising edge, CiA 408).
                self._reset_pending[k] = cia408.is_fault(self.valve_statusword[k])
            self._enabled[k] = enable
            cw = cia408.target_controlword(enable, self._inactive)
            if self._reset_pending[k]:
                cw |= cia408.CW_R
                self._reset_pending[k] = False
            sp = pdo.setpoint_from_current(c.current_A, self._rated_A[k]) if enable else 0
            msg = self._rpdo_msgs[k]
            pack(msg.data, 0, cw, sp)
            self._send(msg)
        now = time.monotonic()
        if now >= self._next_hb_s:
            self._send(self._hb_msg)
            self._next_hb_s = now + self._hb_period_s
        self._send_sync()
        if self.lockstep:
            self._lockstep_wait()
            if self._truth_feed is not None:
                self._truth_feed.sync(self._sync_t_s)

    def _lockstep_wait(self) -> None:
        idx = self.sync_index
        deadline = time.monotonic() + self.cfg.options.lockstep_timeout_ms * 1e-3
        watches = self._every_sync_watches
        while True:
            for w in watches:
                if w.rx_sync < idx and not w.stale:
                    break
            else:
                break
            now = time.monotonic()
            left = deadline - now
            if left <= 0:
                self.counters["lockstep_timeouts"] += 1
                # Silent: not one device answered this SYNC (frames sent before it do not count).
                self._lockstep_silent = all(w.rx_sync < idx for w in watches)
                break
            if now >= self._next_hb_s:  # our heartbeat does not wait for a slow device
                self._send(self._hb_msg)
                self._next_hb_s = now + self._hb_period_s
            self._pump(min(left, self._hb_period_s))
        self._drain()
        for w in self._sync_watches:
            w.on_window_closed(idx)

    def safe(self) -> None:
        """Every valve DISABLED (fail-safe spool), setpoint 0. Real time: with a SYNC, so it acts now;
        lockstep: latched for the next SYNC (time does not advance). Never raises."""
        if self._bus is None:
            return
        for k, msg in enumerate(self._rpdo_msgs):
            self._enabled[k] = False
            self._rpdo_struct.pack_into(msg.data, 0, cia408.CONTROLWORD_DISABLED, 0)
            try:
                self._send(msg)
            except hal.HalError:
                return
        if not self.lockstep and self.is_open:
            try:
                self._send_sync()
            except hal.HalError:
                pass

    def close(self) -> None:
        if self._bus is not None:
            self.safe()
            if self.lockstep and self.is_open:
                try:  # lockstep: the SYNC that makes the latched DISABLED act (the run is over anyway)
                    self._send_sync()
                except hal.HalError:
                    pass
            # Pre-operational: PDOs stop (the bus goes quiet) and the valves' RPDO deadline monitors stop,
            # so they stay DISABLED without a spurious time-out fault.
            for d in self.devices:
                try:
                    self._nmt(P.NMT_PRE_OPERATIONAL, d.node_id)
                except hal.HalError:
                    break
            self._shutdown_bus()
        if self._truth_feed is not None:
            self._truth_feed.close()
            self._truth_feed = None
        self.is_open = False
        self._running = False
        self._closed = True
        self._release()

    # -- optional capabilities ----------------------------------------------------------------------
    def truth(self) -> Sequence[TruthSample]:
        """Ground truth from the emulator's TRUTH frames when ``truth_port`` names its control port
        (a machine has none: empty). Lockstep: every ``write()`` waits for the frame of its SYNC."""
        o = self.cfg.options
        if o.truth_port is None:
            return ()
        self._require_open()
        if self._truth_feed is None:
            feed = TruthFeed(o.host or "127.0.0.1", o.truth_port, self.axes, o.lockstep_timeout_ms * 1e-3)
            feed.open()
            self._truth_feed = feed
            if self.lockstep:
                feed.sync(self._sync_t_s)
        elif not self.lockstep:
            self._truth_feed.poll()
        return self._truth_feed.samples

    def reset_faults(self) -> None:
        """One CiA 408 fault reset (R edge) of every valve in a fault state, with the next command."""
        for k in range(len(self.axes)):
            if cia408.is_fault(self.valve_statusword[k]):
                self._reset_pending[k] = True

    def calibration(self, axis: str) -> AxisCalibration:
        try:
            return self._cal[self.axes.index(axis)]
        except ValueError:
            raise HalConfigError(f"can backend: unknown axis {axis!r}") from None

    # -- diagnostics (off the tick) -----------------------------------------------------------------
    def status(self) -> dict[str, Any]:
        return {"sync_index": self.sync_index, "counters": dict(self.counters),
                "reconfiguring": [j.label for j in self._reconfig if j is not None],
                "devices": [w.describe() for w in self.watches],
                "valves": [{"axis": ax, "statusword": f"0x{self.valve_statusword[k]:04X}",
                            "state": getattr(cia408.state_of(self.valve_statusword[k]), "name", "?"),
                            "rated_current_A": self._rated_A[k]} for k, ax in enumerate(self.axes)],
                "bus_load_worst": self.cfg.load.worst_fraction}


hal.register("can", CanBackend)
