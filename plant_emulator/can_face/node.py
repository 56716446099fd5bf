"""One emulated CANopen device: object dictionary from its EDS, SDO server, NMT, heartbeat, EMCY, PDOs.

The object dictionary is the device's EDS in ``config/`` parsed by the canopen library
(``import_od``), and the SDO protocol is canopen's ``SdoServer`` (expedited and segmented transfers,
abort codes), called with the frames this node is given. NMT, heartbeat production, EMCY and PDOs
are done here, driven by the face's loop, because canopen's own versions run on threads
(``send_periodic``) and the emulator must be deterministic in lockstep.

CiA 301 rules the start-up of the ``can`` backend relies on, enforced here:

- SDO in PRE-OPERATIONAL and OPERATIONAL, PDOs only in OPERATIONAL, nothing but NMT in STOPPED;
- a PDO's mapping can be written only while the PDO is invalid (COB-ID bit 31) and its mapping count
  (sub 0) is 0; a mapping count is accepted only if every entry names an existing, PDO-mappable
  object of the stated length (abort 0x06040041) and they fit in 8 bytes (abort 0x06040042);
- a valid PDO's COB-ID cannot be changed without invalidating it first (abort 0x06090030).
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from canopen import objectdictionary as od_mod
from canopen.objectdictionary import ODVariable
from canopen.sdo import SdoAbortedError, SdoServer

from hal.canopen import pdo
from hal.canopen import protocol as P

Send = Callable[[int, bytes], None]

ABORT_UNSUPPORTED_ACCESS = 0x06010000
ABORT_WRITE_ONLY = 0x06010001
ABORT_READ_ONLY = 0x06010002
ABORT_NO_OBJECT = 0x06020000
ABORT_NOT_MAPPABLE = 0x06040041
ABORT_PDO_LENGTH = 0x06040042
ABORT_LENGTH_MISMATCH = 0x06070010
ABORT_NO_SUBINDEX = 0x06090011
ABORT_VALUE_RANGE = 0x06090030
ABORT_DEVICE_STATE = 0x08000022

_EMCY = struct.Struct("<HB5s")
# What canopen's ODVariable.decode_raw gives back (and an object's value can be).
ODValue = int | float | str | bytes | bytearray

_TYPE_CODE = {od_mod.BOOLEAN: "?", od_mod.INTEGER8: "b", od_mod.INTEGER16: "h", od_mod.INTEGER32: "i",
              od_mod.UNSIGNED8: "B", od_mod.UNSIGNED16: "H", od_mod.UNSIGNED32: "I", od_mod.REAL32: "f"}


@dataclass(slots=True)
class PdoConfig:
    """A PDO as the device's 0x1400/0x1600 or 0x1800/0x1A00 describe it now."""

    valid: bool
    cob_id: int
    transmission: int
    event_timer_ms: int
    keys: tuple[tuple[int, int], ...]
    struct: struct.Struct | None
    sync_count: int = 0
    next_event_s: float = 0.0


class EmulatedNode:
    """The CANopen layer of one device; a profile subclass supplies live values and behaviour."""

    PROFILE = 0
    NAME = "device"

    def __init__(self, node_id: int, eds: str | Path, send: Send, axis: str = "", role: str = "") -> None:
        self.node_id = node_id
        self.axis = axis
        self.role = role
        self.object_dictionary = od_mod.import_od(str(eds), node_id)
        self._send = send
        self.store: dict[tuple[int, int], bytes] = {}
        self.live: dict[tuple[int, int], int | float] = {}
        self.sdo = SdoServer(P.SDO_RX_BASE + node_id, P.SDO_TX_BASE + node_id, self)
        self.sdo.network = self  # type: ignore[assignment]  # canopen calls network.send_message
        self.nmt_state = P.STATE_BOOTUP
        self.heartbeat_stopped = False  # fault injection: the heartbeat producer dies
        self.pdo_stopped = False  # fault injection: TPDOs stop
        self._next_hb_s = 0.0
        self.tpdo = self._pdo_config(0x1800, 0x1A00)
        self.error_register = 0
        self.sdo_log: list[tuple[str, int, int, bytes]] = []  # (op, index, subindex, data): start-up tests
        self.counters = {"sdo": 0, "tpdo": 0, "emcy": 0, "heartbeats": 0, "nmt": 0}

    # -- canopen's SdoServer calls these ------------------------------------------------------------
    def send_message(self, can_id: int, data: bytes | bytearray, remote: bool = False) -> None:
        if self.nmt_state == P.STATE_STOPPED:
            return
        self._send(can_id, bytes(data))

    def _var(self, index: int, subindex: int) -> ODVariable:
        if index not in self.object_dictionary:
            raise SdoAbortedError(ABORT_NO_OBJECT)
        obj = self.object_dictionary[index]
        if isinstance(obj, ODVariable):
            if subindex != 0:
                raise SdoAbortedError(ABORT_NO_SUBINDEX)
            return obj
        if subindex not in obj:
            raise SdoAbortedError(ABORT_NO_SUBINDEX)
        return obj[subindex]

    def value(self, index: int, subindex: int = 0) -> ODValue:
        """The present value of an object (live, written, or the EDS default)."""
        var = self._var(index, subindex)
        key = (index, subindex)
        if key in self.live:
            return self.live[key]
        if key in self.store:
            return var.decode_raw(self.store[key])
        if var.value is not None:
            return var.value
        return var.default if var.default is not None else 0

    def get_data(self, index: int, subindex: int, check_readable: bool = False) -> bytes:
        var = self._var(index, subindex)
        if check_readable and not var.readable:
            raise SdoAbortedError(ABORT_WRITE_ONLY)
        data = var.encode_raw(self.value(index, subindex))
        self.sdo_log.append(("read", index, subindex, data))
        return data

    def set_data(self, index: int, subindex: int, data: bytes | bytearray, check_writable: bool = False) -> None:
        var = self._var(index, subindex)
        if check_writable and not var.writable:
            raise SdoAbortedError(ABORT_READ_ONLY)
        if var.data_type in od_mod.NUMBER_TYPES and 8 * len(data) != len(var):
            raise SdoAbortedError(ABORT_LENGTH_MISMATCH)
        data = bytes(data)
        self._check_write(index, subindex, var, data)
        self.store[(index, subindex)] = data
        self.sdo_log.append(("write", index, subindex, data))
        self.on_write(index, subindex, var.decode_raw(data))

    # -- CiA 301 write rules -------------------------------------------------------------------------
    def _check_write(self, index: int, subindex: int, var: ODVariable, data: bytes) -> None:
        comm_of_mapping = {0x1A00: 0x1800, 0x1600: 0x1400}
        if index in comm_of_mapping:
            comm = comm_of_mapping[index]
            cob = int(self.value(comm, 1))
            if subindex > 0:
                if not cob & P.PDO_COB_ID_INVALID or int(self.value(index, 0)) != 0:
                    raise SdoAbortedError(ABORT_DEVICE_STATE)
            else:
                n = int(var.decode_raw(data))  # sub-index 0 of a mapping: UNSIGNED8
                if n and not cob & P.PDO_COB_ID_INVALID:
                    raise SdoAbortedError(ABORT_DEVICE_STATE)
                bits = 0
                for k in range(1, n + 1):
                    entry = int(self.value(index, k))
                    idx, sub, length = pdo.unpack_mapping(entry)
                    try:
                        target = self._var(idx, sub)
                    except SdoAbortedError:
                        raise SdoAbortedError(ABORT_NOT_MAPPABLE) from None
                    if not target.pdo_mappable or len(target) != length:
                        raise SdoAbortedError(ABORT_NOT_MAPPABLE)
                    bits += length
                if bits > 64:
                    raise SdoAbortedError(ABORT_PDO_LENGTH)
        if index in (0x1400, 0x1800) and subindex == 1:
            old = int(self.value(index, 1))
            new = int(var.decode_raw(data))  # a COB-ID: UNSIGNED32
            if (not old & P.PDO_COB_ID_INVALID and not new & P.PDO_COB_ID_INVALID
                    and (old & 0x7FF) != (new & 0x7FF)):
                raise SdoAbortedError(ABORT_VALUE_RANGE)

    def on_write(self, index: int, subindex: int, value: ODValue) -> None:
        """A parameter changed (profile subclasses extend)."""
        if index in (0x1800, 0x1A00):
            self.tpdo = self._pdo_config(0x1800, 0x1A00)

    def _pdo_config(self, comm: int, mapping: int) -> PdoConfig:
        cob = int(self.value(comm, 1))
        n = int(self.value(mapping, 0))
        keys = []
        codes = []
        for k in range(1, n + 1):
            idx, sub, _ = pdo.unpack_mapping(int(self.value(mapping, k)))
            keys.append((idx, sub))
            data_type = self._var(idx, sub).data_type
            if data_type is None:  # an object without a type has no PDO encoding
                raise SdoAbortedError(ABORT_NOT_MAPPABLE)
            codes.append(_TYPE_CODE[data_type])
        try:
            timer = int(self.value(comm, 5))
        except SdoAbortedError:
            timer = 0
        return PdoConfig(valid=not cob & P.PDO_COB_ID_INVALID and n > 0, cob_id=cob & 0x7FF,
                         transmission=int(self.value(comm, 2)), event_timer_ms=timer, keys=tuple(keys),
                         struct=struct.Struct("<" + "".join(codes)) if codes else None)

    # -- NMT ----------------------------------------------------------------------------------------
    def boot(self, now_s: float) -> None:
        """Power on: boot-up message, then PRE-OPERATIONAL (CiA 301 7.2.8.3.2)."""
        self._send(P.HEARTBEAT_BASE + self.node_id, bytes([P.STATE_BOOTUP]))
        self.nmt_state = P.STATE_PRE_OPERATIONAL
        self._next_hb_s = now_s

    def on_nmt(self, command: int, now_s: float) -> None:
        self.counters["nmt"] += 1
        if command == P.NMT_START:
            self.nmt_state = P.STATE_OPERATIONAL
            self.on_start(now_s)
        elif command == P.NMT_STOP:
            self.nmt_state = P.STATE_STOPPED
        elif command == P.NMT_PRE_OPERATIONAL:
            self.nmt_state = P.STATE_PRE_OPERATIONAL
        elif command in (P.NMT_RESET_NODE, P.NMT_RESET_COMMUNICATION):
            if command == P.NMT_RESET_NODE:
                self.store.clear()
            else:
                for key in [k for k in self.store if 0x1000 <= k[0] <= 0x1FFF]:
                    del self.store[key]
            self.on_write(0x1800, 0, 0)
            self.on_reset()
            self.boot(now_s)

    def on_start(self, now_s: float) -> None:
        self.tpdo = self._pdo_config(0x1800, 0x1A00)
        self.tpdo.sync_count = 0
        self.tpdo.next_event_s = now_s

    def on_reset(self) -> None:
        """NMT reset: profile state back to power-on (subclasses)."""

    def on_sdo(self, data: bytes) -> None:
        if self.nmt_state in (P.STATE_PRE_OPERATIONAL, P.STATE_OPERATIONAL):
            self.counters["sdo"] += 1
            self.sdo.on_request(self.sdo.rx_cobid, data, 0.0)

    # -- heartbeat, EMCY ----------------------------------------------------------------------------
    def heartbeat_due(self, now_s: float) -> bool:
        period_ms = int(self.value(0x1017, 0))
        if period_ms <= 0 or self.heartbeat_stopped or self.nmt_state == P.STATE_BOOTUP:
            return False
        if now_s >= self._next_hb_s:
            self._next_hb_s = max(self._next_hb_s + period_ms * 1e-3, now_s)
            return True
        return False

    def send_heartbeat(self) -> None:
        self.counters["heartbeats"] += 1
        self._send(P.HEARTBEAT_BASE + self.node_id, bytes([self.nmt_state]))

    def timers(self, now_s: float) -> None:
        if self.heartbeat_due(now_s):
            self.send_heartbeat()

    def emcy(self, code: int, register_bits: int = 0x01, manufacturer: bytes = b"") -> None:
        """Send an EMCY (CiA 301 7.2.7): u16 error code, u8 error register 0x1001, 5 manufacturer bytes."""
        self.error_register = 0 if code == P.EMCY_NO_ERROR else (self.error_register | register_bits | 0x01)
        self.live[(0x1001, 0)] = self.error_register
        if self.nmt_state == P.STATE_STOPPED:
            return
        self.counters["emcy"] += 1
        cob = int(self.value(0x1014, 0)) & 0x7FF
        self._send(cob, _EMCY.pack(code, self.error_register, manufacturer[:5].ljust(5, b"\0")))

    # -- TPDO ---------------------------------------------------------------------------------------
    def tpdo_frame(self) -> bytes | None:
        cfg = self.tpdo
        if cfg.struct is None:
            return None
        live = self.live
        return cfg.struct.pack(*[live.get(k, 0) for k in cfg.keys])

    def _emit_tpdo(self) -> None:
        frame = self.tpdo_frame()
        if frame is not None:
            self.counters["tpdo"] += 1
            self._send(self.tpdo.cob_id, frame)

    def tpdo_on_sync(self) -> bool:
        """SYNC received: is the synchronous TPDO due (every n-th SYNC, CiA 301 type 1..240)?"""
        cfg = self.tpdo
        if self.nmt_state != P.STATE_OPERATIONAL or not cfg.valid or self.pdo_stopped:
            return False
        if not 1 <= cfg.transmission <= P.TT_SYNC_MAX:
            return False
        cfg.sync_count += 1
        if cfg.sync_count >= cfg.transmission:
            cfg.sync_count = 0
            return True
        return False

    def tpdo_event_due(self, now_s: float) -> bool:
        cfg = self.tpdo
        if (self.nmt_state != P.STATE_OPERATIONAL or not cfg.valid or self.pdo_stopped
                or cfg.transmission < P.TT_EVENT_MANUFACTURER or cfg.event_timer_ms <= 0):
            return False
        if now_s >= cfg.next_event_s:
            cfg.next_event_s = max(cfg.next_event_s + cfg.event_timer_ms * 1e-3, now_s)
            return True
        return False

    def describe(self) -> dict:
        return {"node_id": self.node_id, "axis": self.axis, "role": self.role,
                "nmt_state": P.STATE_NAMES.get(self.nmt_state, hex(self.nmt_state)),
                "tpdo": {"valid": self.tpdo.valid, "cob_id": self.tpdo.cob_id,
                         "transmission": self.tpdo.transmission,
                         "mapping": [f"0x{i:04X}.{s:02X}" for i, s in self.tpdo.keys]},
                "heartbeat_ms": int(self.value(0x1017, 0)), "heartbeat_stopped": self.heartbeat_stopped,
                "pdo_stopped": self.pdo_stopped, "error_register": self.error_register, "counters": dict(self.counters)}
