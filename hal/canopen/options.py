"""Options of the ``can`` backend (``[hal.options]``), validated, and the resolved device map.

Bus options are python-can's (``interface``, ``channel``, ``bitrate``; ``host``/``port`` for the
``socketcand`` interface; anything else in ``bus_kwargs``). Every axis has four CANopen devices:
``valve`` (CiA 408), ``position`` (CiA 406), ``p_head`` and ``p_rod`` (CiA 404). An axis or device
left out gets the default node ids of its axis index i (0-based): valve 1 + 4i, position 2 + 4i,
p_head 3 + 4i, p_rod 4 + 4i; COB-IDs default to the pre-defined connection set (TPDO1 0x180 + id,
RPDO1 0x200 + id). A bad option is a ``HalOptionsError`` naming it, ``hal.options.<path>: reason``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from hal.calibration import AxisCalibration
from hal.canopen import pdo
from hal.canopen import protocol as P
from hal.canopen.busload import BusLoad, FrameLoad, bus_load
from hal.canopen.cia408 import ValveState
from hal.errors import HalOptionsError
from hal.options import PREFIX, option_errors

#: CiA 303-2 physical unit codes (prefix << 24 | unit << 16) and their size in Pa.
PRESSURE_UNITS: dict[str, tuple[int, float]] = {
    "Pa": (0x00220000, 1.0),
    "kPa": (0x03220000, 1e3),
    "MPa": (0x06220000, 1e6),
    "mbar": (0xFD4E0000, 1e2),
    "bar": (0x004E0000, 1e5),
}

ROLES = ("valve", "position", "p_head", "p_rod")
PROFILE_OF_ROLE = {"valve": 408, "position": 406, "p_head": 404, "p_rod": 404}
ROLE_TEXT = {"valve": "valve", "position": "position sensor", "p_head": "head pressure transmitter",
             "p_rod": "rod pressure transmitter"}


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


def _bad(path: str, reason: str) -> HalOptionsError:
    return HalOptionsError([(path, reason)], "can backend: ")


class IdentityOptions(_Strict):
    """Expected 0x1018 identity; a field left out is not checked."""

    vendor_id: int | None = Field(None, ge=0, le=0xFFFFFFFF)
    product_code: int | None = Field(None, ge=0, le=0xFFFFFFFF)
    revision: int | None = Field(None, ge=0, le=0xFFFFFFFF)


class _Device(_Strict):
    node_id: int | None = Field(None, ge=1, le=P.MAX_NODE_ID)
    tpdo_cob_id: int | None = Field(None, ge=0x081, le=0x7FF, description="TPDO1 COB-ID (0x1800.01)")
    identity: IdentityOptions | None = None


class ValveOptions(_Device):
    rpdo_cob_id: int | None = Field(None, ge=0x081, le=0x7FF, description="RPDO1 COB-ID (0x1400.01)")
    rated_current_mA: float | None = Field(
        None, gt=0, le=1000, description="current for setpoint 16384 (100 %); None: read the valve's 0x2001")
    hold_setpoint_percent: float = Field(0.0, ge=-100, le=100, description="0x6314.01, the HOLD state's setpoint")


class PositionOptions(_Device):
    resolution_m: float = Field(25e-6, gt=0, le=1e-3, description="measuring step, checked against 0x6005.01")
    offset_m: float = 0.0
    velocity: bool = Field(False, description="map 0x6030.01 speed into the TPDO (2 bytes more per frame)")
    transmission: Literal["sync", "event"] | None = None
    event_timer_ms: int = Field(1, ge=1, le=65535, description="0x1800.05 when transmission is 'event'")


class PressureOptions(_Device):
    format: Literal["int16", "int32", "real32"] = "int16"
    unit: Literal["Pa", "kPa", "MPa", "mbar", "bar"] = "bar"
    decimal_digits: int = Field(2, ge=0, le=6, description="0x6132.01")
    full_scale_Pa: float = Field(25e6, gt=0, description="measuring range of the transmitter (250 bar)")
    transmission: Literal["sync", "event"] | None = None
    event_timer_ms: int = Field(1, ge=1, le=65535)


class AxisOptions(_Strict):
    valve: ValveOptions = ValveOptions()
    position: PositionOptions = PositionOptions()
    p_head: PressureOptions = PressureOptions()
    p_rod: PressureOptions = PressureOptions()


class CanOptions(_Strict):
    interface: str = "socketcan"
    channel: str = "can0"
    bitrate: int = Field(1_000_000, ge=10_000, le=1_000_000)
    host: str | None = None
    port: int | None = Field(None, ge=1, le=65535)
    bus_kwargs: dict[str, Any] = Field(default_factory=dict)
    lockstep: bool = False
    truth_port: int | None = Field(None, ge=1, le=65535, description="an emulator's UDP control port on host: "
                                   "ground truth (TRUTH frames) for experiments")
    lockstep_timeout_ms: float = Field(100.0, gt=0, description="lockstep: wait this long for the TPDOs of a SYNC")
    master_node_id: int = Field(127, ge=1, le=P.MAX_NODE_ID, description="our heartbeat is 0x700 + this")
    # Heartbeats only prove a node is alive: the fast checks are the PDOs' (5 ms) and the valve's RPDO
    # deadline (10 ms). 50 ms keeps the nine heartbeats at 1.2 % of a 1 Mbit/s bus (20 ms: 2.9 %).
    heartbeat_ms: int = Field(50, ge=1, le=65535, description="0x1017 producer time of every device and ours")
    heartbeat_timeout_ms: int = Field(150, ge=1, le=65535, description="consumer time-out, both directions (0x1016)")
    pdo_timeout_ms: float = Field(5.0, gt=0, description="a device's TPDO missing this long: device fault")
    bus_silent_ms: float = Field(20.0, gt=0, description="no frame at all for this long: link lost")
    valve_rpdo_timeout_ms: int = Field(10, ge=1, le=65535, description="0x1400.05 of each valve: its own watchdog")
    valve_status_every_sync: int = Field(10, ge=1, le=240, description="valve status TPDO every n-th SYNC (0x1800.02)")
    sensor_transmission: Literal["sync", "event"] = "sync"
    inactive_state: Literal["hold", "disabled"] = Field("hold", description="CiA 408 state for enable = False")
    sdo_timeout_ms: float = Field(300.0, gt=0)
    startup_timeout_ms: float = Field(2000.0, gt=0)
    activate_timeout_ms: float = Field(20.0, gt=0, description="enabled valve not ACTIVE after this: device fault")
    bad_frame_limit: int = Field(5, ge=1, description="malformed frames from one device within the window: fault")
    bad_frame_window_ms: float = Field(1000.0, gt=0)
    send_failure_limit: int = Field(10, ge=1, description="consecutive failed transmissions: link lost")
    bus_error_limit: int = Field(10, ge=1, description="error frames within bad_frame_window_ms: fault on every axis")
    axes: dict[str, AxisOptions] = Field(default_factory=dict)


# -- resolved --------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class DeviceSpec:
    """One configured CANopen device, every default filled in."""

    axis: str
    axis_index: int
    role: str  # valve | position | p_head | p_rod
    node_id: int
    profile: int  # 408 / 406 / 404 (low 16 bits of 0x1000)
    tpdo_cob_id: int
    tpdo: pdo.PdoLayout
    tpdo_transmission: int  # 0x1800.02
    tpdo_event_timer_ms: int  # 0x1800.05 (0: none)
    rpdo_cob_id: int | None = None
    rpdo: pdo.PdoLayout | None = None
    identity: IdentityOptions | None = None
    label: str = ""  # "x valve (node 1)": the prefix of every fault text of this device

    @property
    def sync_every(self) -> int:
        """n of a TPDO sent on every n-th SYNC (transmission type 1..240); 0 for an event-driven one."""
        return self.tpdo_transmission if 1 <= self.tpdo_transmission <= P.TT_SYNC_MAX else 0

    @property
    def heartbeat_cob_id(self) -> int:
        return P.HEARTBEAT_BASE + self.node_id

    @property
    def emcy_cob_id(self) -> int:
        return P.EMCY_BASE + self.node_id


@dataclass(frozen=True, slots=True)
class CanConfig:
    options: CanOptions
    axes: tuple[str, ...]
    devices: tuple[DeviceSpec, ...]
    calibrations: tuple[AxisCalibration, ...]
    pressure_Pa_per_count: tuple[float, ...]
    load: BusLoad
    period_s: float

    def axis_options(self, axis: str) -> AxisOptions:
        return self.options.axes.get(axis) or AxisOptions()

    def device(self, axis: str, role: str) -> DeviceSpec:
        for d in self.devices:
            if d.axis == axis and d.role == role:
                return d
        raise KeyError((axis, role))

    @property
    def inactive_state(self) -> ValveState:
        return ValveState.HOLD if self.options.inactive_state == "hold" else ValveState.DISABLED


def parse(options: Mapping[str, Any]) -> CanOptions:
    try:
        return CanOptions.model_validate(dict(options))
    except ValidationError as exc:
        raise HalOptionsError(option_errors(exc, CanOptions), "can backend: ") from None


def resolve(options: Mapping[str, Any], axes: Sequence[str], period_s: float) -> CanConfig:
    """Validate, fill defaults, check consistency (ids, COB-IDs, scaling, bus load)."""
    o = parse(options)
    unknown = sorted(set(o.axes) - set(axes))
    if unknown:
        raise _bad(f"{PREFIX}.axes", f"unknown axis(es) {unknown}; configured: {list(axes)}")
    if o.interface == "socketcand" and (o.host is None or o.port is None):
        raise HalOptionsError([(f"{PREFIX}.{k}", "needed by interface 'socketcand'")
                               for k in ("host", "port") if getattr(o, k) is None], "can backend: ")
    devices: list[DeviceSpec] = []
    cals: list[AxisCalibration] = []
    pa_per_count: list[float] = []
    for i, ax in enumerate(axes):
        a = o.axes.get(ax, AxisOptions())
        base = f"{PREFIX}.axes.{ax}"
        ids = {r: getattr(a, r).node_id or (1 + ROLES.index(r) + 4 * i) for r in ROLES}
        for r in ROLES:
            if ids[r] > P.MAX_NODE_ID:
                raise _bad(f"{base}.{r}.node_id", f"default {ids[r]} exceeds {P.MAX_NODE_ID}; "
                                                   f"set the node ids of axis {ax!r}")
        v = a.valve
        devices.append(DeviceSpec(
            axis=ax, axis_index=i, role="valve", node_id=ids["valve"], profile=408,
            tpdo_cob_id=v.tpdo_cob_id or P.TPDO1_BASE + ids["valve"], tpdo=pdo.valve_tpdo_layout(),
            tpdo_transmission=o.valve_status_every_sync, tpdo_event_timer_ms=0,
            rpdo_cob_id=v.rpdo_cob_id or P.RPDO1_BASE + ids["valve"], rpdo=pdo.valve_rpdo_layout(),
            identity=v.identity, label=f"{ax} valve (node {ids['valve']})"))
        pos = a.position
        tr = pos.transmission or o.sensor_transmission
        if o.lockstep and tr != "sync":
            raise _bad(f"{base}.position.transmission", "lockstep needs 'sync' (each SYNC advances the plant "
                                                         "one period; an event timer has no meaning there)")
        devices.append(DeviceSpec(
            axis=ax, axis_index=i, role="position", node_id=ids["position"], profile=406,
            tpdo_cob_id=pos.tpdo_cob_id or P.TPDO1_BASE + ids["position"],
            tpdo=pdo.position_tpdo_layout(pos.velocity),
            tpdo_transmission=1 if tr == "sync" else P.TT_EVENT_MANUFACTURER,
            tpdo_event_timer_ms=0 if tr == "sync" else pos.event_timer_ms,
            identity=pos.identity, label=f"{ax} position sensor (node {ids['position']})"))
        scalings = []
        for r in ("p_head", "p_rod"):
            p = getattr(a, r)
            tr = p.transmission or o.sensor_transmission
            if o.lockstep and tr != "sync":
                raise _bad(f"{base}.{r}.transmission", "lockstep needs 'sync'")
            unit_Pa = PRESSURE_UNITS[p.unit][1]
            per_count = unit_Pa * 10.0 ** (-p.decimal_digits)
            if p.format == "int16" and 32767 * per_count < p.full_scale_Pa:
                raise _bad(f"{base}.{r}",
                           f"an int16 process value in {per_count:g} Pa steps tops out at "
                           f"{32767 * per_count / 1e6:g} MPa, below full_scale_Pa {p.full_scale_Pa / 1e6:g} MPa "
                           "(fewer decimal_digits, a bigger unit, or format 'int32')")
            scalings.append((per_count, p.full_scale_Pa))
            devices.append(DeviceSpec(
                axis=ax, axis_index=i, role=r, node_id=ids[r], profile=404,
                tpdo_cob_id=p.tpdo_cob_id or P.TPDO1_BASE + ids[r], tpdo=pdo.pressure_tpdo_layout(p.format),
                tpdo_transmission=1 if tr == "sync" else P.TT_EVENT_MANUFACTURER,
                tpdo_event_timer_ms=0 if tr == "sync" else p.event_timer_ms,
                identity=p.identity, label=f"{ax} {ROLE_TEXT[r]} (node {ids[r]})"))
        if scalings[0] != scalings[1]:
            raise _bad(f"{base}.p_rod", f"{base}.p_head and {base}.p_rod: both transmitters of an axis need the "
                                        "same unit, decimal_digits and full_scale_Pa (one calibration per axis)")
        per_count, full_scale = scalings[0]
        span = full_scale / per_count
        if abs(span - round(span)) > 1e-6 * span:
            raise _bad(f"{base}.p_head.full_scale_Pa",
                       f"{full_scale} Pa is not a whole number of {per_count:g} Pa steps")
        cals.append(AxisCalibration(position_resolution_m=pos.resolution_m, position_offset_m=pos.offset_m,
                                    pressure_full_scale_Pa=full_scale, pressure_span_counts=round(span)))
        pa_per_count.append(per_count)
    if o.lockstep and o.lockstep_timeout_ms >= o.valve_rpdo_timeout_ms:
        raise _bad(f"{PREFIX}.lockstep_timeout_ms",
                   f"{PREFIX}.lockstep_timeout_ms ({o.lockstep_timeout_ms:g}) must be below "
                   f"{PREFIX}.valve_rpdo_timeout_ms ({o.valve_rpdo_timeout_ms}): waiting that long in lockstep for a "
                   "silent device would trip the valves' own RPDO time-out first")
    if o.activate_timeout_ms * 1e-3 <= o.valve_status_every_sync * period_s:
        raise _bad(f"{PREFIX}.activate_timeout_ms",
                   f"({o.activate_timeout_ms:g} ms) must exceed the valve status period, valve_status_every_sync x "
                   f"period = {o.valve_status_every_sync * period_s * 1e3:g} ms")
    _check_ids(o, devices)
    load = configured_load(o, devices, period_s)
    if load.worst_fraction > 1.0:
        raise _bad(
            f"{PREFIX}.bitrate", f"this configuration needs {load.worst_bits_per_s / 1e3:.0f} kbit/s "
            f"with worst-case bit stuffing at a {period_s * 1e3:g} ms cycle, more than the "
            f"{o.bitrate / 1e3:.0f} kbit/s bus ({100 * load.worst_fraction:.0f} %): fewer devices per bus, "
            "smaller PDOs, or a slower cycle")
    return CanConfig(o, tuple(axes), tuple(devices), tuple(cals), tuple(pa_per_count), load, period_s)


def _check_ids(o: CanOptions, devices: Sequence[DeviceSpec]) -> None:
    nodes: dict[int, str] = {o.master_node_id: "master_node_id"}
    for d in devices:
        where = f"{PREFIX}.axes.{d.axis}.{d.role}.node_id"
        if d.node_id in nodes:
            raise _bad(where, f"node id {d.node_id} already used by {nodes[d.node_id]}")
        nodes[d.node_id] = where
    cobs: dict[int, str] = {P.NMT_COB_ID: "NMT", P.SYNC_COB_ID: "SYNC"}
    for nid in nodes:
        for base, what in ((P.EMCY_BASE, "EMCY"), (P.SDO_TX_BASE, "SDO"), (P.SDO_RX_BASE, "SDO"),
                           (P.HEARTBEAT_BASE, "heartbeat")):
            cobs[base + nid] = f"{what} of node {nid}"
    for d in devices:
        for cob, name in ((d.tpdo_cob_id, "tpdo_cob_id"), (d.rpdo_cob_id, "rpdo_cob_id")):
            if cob is None:
                continue
            if cob in cobs:
                raise _bad(f"{PREFIX}.axes.{d.axis}.{d.role}.{name}",
                           f"COB-ID 0x{cob:03X} collides with the {cobs[cob]}")
            cobs[cob] = f"{name} of {d.label}"


def configured_load(o: CanOptions, devices: Sequence[DeviceSpec], period_s: float) -> BusLoad:
    """Frames per second of the cyclic traffic this configuration produces (SDO/EMCY excluded)."""
    cycle_hz = 1.0 / period_s
    frames = [FrameLoad("SYNC (0x080, no counter)", 0, cycle_hz)]
    for d in devices:
        if d.rpdo is not None:
            frames.append(FrameLoad(f"{d.axis} valve RPDO1", d.rpdo.dlc, cycle_hz))
        if d.tpdo_event_timer_ms:
            per_s = 1000.0 / d.tpdo_event_timer_ms
        else:
            per_s = cycle_hz / max(1, d.tpdo_transmission)
        frames.append(FrameLoad(f"{d.axis} {d.role} TPDO1", d.tpdo.dlc, per_s))
    n_nodes = len(devices) + 1  # every device and the master
    frames.append(FrameLoad(f"heartbeats ({n_nodes} nodes, {o.heartbeat_ms} ms)", 1, n_nodes * 1000.0 / o.heartbeat_ms))
    return bus_load(frames, o.bitrate)


def pdo_timeout_cycles(o: CanOptions, period_s: float) -> int:
    """SYNCs a per-SYNC TPDO may go unanswered before the device is stale (at least 1)."""
    return max(1, math.ceil(o.pdo_timeout_ms * 1e-3 / period_s - 1e-9))
