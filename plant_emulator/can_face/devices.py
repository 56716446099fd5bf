"""The three emulated device profiles on top of ``EmulatedNode``.

- ``ValveNode`` (CiA 408): RPDO1 (control word 0x6040 + setpoint 0x6300.01), synchronous RPDOs acted
  on at the next SYNC, the device state machine, the RPDO deadline monitor (0x1400.05) and the
  heartbeat consumer (0x1016), both armed by the first frame they watch; either expiring, or an
  injected internal fault, starts the fault reaction (EMCY 0x8250 / 0x8130 / the given code) and
  takes the spool to its fail-safe position. The current the plant gets: ACTIVE -> setpoint x rated
  / 16384; HOLD, FAULT_HOLD -> the hold setpoint 0x6314.01; otherwise the fail-safe current.
- ``PositionNode`` (CiA 406): the plant's quantised position in 0x6005.01 steps, a speed value from
  successive samples, 0x6400.01 bit 0 when no valid position (magnet lost), alarm 0x6503 bit 0.
  Both sensors send EMCY 0x7300 (sensor) when their measurement becomes invalid, 0x0000 when it is back.
- ``PressureNode`` (CiA 404): the plant's ADC counts converted to the process value in the unit
  0x6131.01 with 0x6132.01 decimals (INT16 0x7130, INT32 0x9130, REAL32 0x6130), AI status 0x6150.
"""

from __future__ import annotations

from pathlib import Path

from hal.calibration import AxisCalibration
from hal.canopen import cia408, pdo
from hal.canopen import protocol as P
from hal.canopen.cia408 import ValveState
from hal.canopen.options import PRESSURE_UNITS
from plant_emulator.can_face.node import EmulatedNode, PdoConfig, Send
from plant_emulator.can_face.valve_dsm import ValveDsm
from plant_emulator.params import packaged_data_dir

# The EDS files are package data (config/, shipped as hydrotrack_config), not site configuration:
# $HYDROTRACK_CONFIG_DIR does not move them.
CONFIG_DIR = packaged_data_dir()
VALVE_EDS = CONFIG_DIR / "cia408_valve.eds"
POSITION_EDS = CONFIG_DIR / "cia406_position.eds"
PRESSURE_EDS = CONFIG_DIR / "cia404_pressure.eds"

_UNIT_PA = dict(PRESSURE_UNITS.values())


class _SensorMixin:
    """A sensor reports losing its measurement with EMCY 0x7300 and getting it back with 0x0000."""

    _ok: bool

    def _report(self, valid: bool) -> None:
        if valid != self._ok and self.nmt_state == P.STATE_OPERATIONAL:  # type: ignore[attr-defined]
            self.emcy(P.EMCY_NO_ERROR if valid else P.EMCY_SENSOR, 0 if valid else 0x01)  # type: ignore[attr-defined]
        self._ok = valid


class ValveNode(EmulatedNode):
    PROFILE = 408

    def __init__(self, node_id: int, send: Send, rated_current_A: float, failsafe_current_A: float = 0.0,
                 axis: str = "", eds: Path = VALVE_EDS) -> None:
        self.dsm = ValveDsm()
        self.rated_current_A = float(rated_current_A)
        self.failsafe_current_A = float(failsafe_current_A)
        self._pending: tuple[int, int] | None = None  # synchronous RPDO waiting for its SYNC
        self.setpoint = 0
        self.last_rpdo_s = -1.0  # < 0: deadline monitor not armed
        self.last_master_hb_s = -1.0  # < 0: heartbeat consumer not armed
        self.fault_code = 0
        super().__init__(node_id, eds, send, axis, "valve")
        self.store[(0x2001, 0)] = (round(self.rated_current_A * 1e6)).to_bytes(4, "little")
        self.rpdo = self._pdo_config(0x1400, 0x1600)
        self.counters.update(rpdo=0, rpdo_bad=0, faults=0)
        self._publish()

    # -- configuration -----------------------------------------------------------------------------
    def on_write(self, index: int, subindex: int, value) -> None:
        super().on_write(index, subindex, value)
        if index in (0x1400, 0x1600):
            self.rpdo = self._pdo_config(0x1400, 0x1600)
        elif index == 0x6040:
            self.dsm.on_controlword(int(value))  # an SDO write of the control word acts at once
            self._publish()
        elif index == 0x1016:
            self.last_master_hb_s = -1.0

    def on_start(self, now_s: float) -> None:
        super().on_start(now_s)
        self.rpdo = self._pdo_config(0x1400, 0x1600)
        self.last_rpdo_s = -1.0
        self.last_master_hb_s = -1.0

    def on_reset(self) -> None:
        self.dsm = ValveDsm()
        self._pending = None
        self.setpoint = 0
        self._publish()

    @property
    def rpdo_deadline_ms(self) -> int:
        return int(self.value(0x1400, 5))

    @property
    def heartbeat_consumer(self) -> tuple[int, int]:
        """(producer node id, time-out ms) of 0x1016.01."""
        v = int(self.value(0x1016, 1))
        return (v >> 16) & 0x7F, v & 0xFFFF

    # -- frames ------------------------------------------------------------------------------------
    def on_rpdo(self, data: bytes, now_s: float) -> None:
        cfg = self.rpdo
        if self.nmt_state != P.STATE_OPERATIONAL or not cfg.valid or cfg.struct is None:
            return
        if len(data) < cfg.struct.size:
            self.counters["rpdo_bad"] += 1
            self.emcy(P.EMCY_PDO_LENGTH, 0x10)
            return
        values = cfg.struct.unpack_from(data)
        cw = sp = None
        for key, v in zip(cfg.keys, values, strict=True):
            if key == (0x6040, 0):
                cw = v
            elif key == (0x6300, 1):
                sp = v
        self.counters["rpdo"] += 1
        self.last_rpdo_s = now_s
        cw = self.dsm.last_controlword if cw is None else cw
        sp = self.setpoint if sp is None else sp
        if cfg.transmission <= P.TT_SYNC_MAX:
            self._pending = (cw, sp)  # synchronous: acts at the next SYNC
        else:
            self._apply(cw, sp)

    def on_master_heartbeat(self, producer: int, now_s: float) -> None:
        node, _ = self.heartbeat_consumer
        if node == producer:
            self.last_master_hb_s = now_s

    def on_sync_actuate(self) -> None:
        """SYNC: the buffered synchronous RPDO takes effect; a fault reaction completes."""
        self.dsm.complete_reaction()
        if self._pending is not None and self.nmt_state == P.STATE_OPERATIONAL:
            cw, sp = self._pending
            self._pending = None
            self._apply(cw, sp)
        self._publish()

    def _apply(self, controlword: int, setpoint: int) -> None:
        self.dsm.on_controlword(controlword)
        self.setpoint = setpoint
        self._publish()

    def timers(self, now_s: float) -> None:
        super().timers(now_s)
        if self.dsm.state == ValveState.FAULT_REACTION:  # the reaction ends within a device cycle (~1 ms)
            self.dsm.complete_reaction()
            self._publish()
        if self.nmt_state != P.STATE_OPERATIONAL:
            return
        deadline = self.rpdo_deadline_ms
        if deadline > 0 and self.last_rpdo_s >= 0 and now_s - self.last_rpdo_s > deadline * 1e-3:
            self.last_rpdo_s = -1.0  # re-armed by the next RPDO
            self.fault(P.EMCY_RPDO_TIMEOUT, 0x10)
        node, timeout_ms = self.heartbeat_consumer
        if (node and timeout_ms and self.last_master_hb_s >= 0
                and now_s - self.last_master_hb_s > timeout_ms * 1e-3):
            self.last_master_hb_s = -1.0
            self.fault(P.EMCY_HEARTBEAT, 0x10)

    def fault(self, code: int, register_bits: int = 0x01) -> None:
        """A detected fault: fault reaction (spool to fail-safe) and its EMCY (TR8)."""
        if self.dsm.fault():
            self.counters["faults"] += 1
            self.fault_code = code
            self.emcy(code, register_bits)
        self._publish()

    def _publish(self) -> None:
        self.live[(0x6041, 0)] = self.dsm.statusword
        self.live[(0x6040, 0)] = self.dsm.last_controlword
        self.live[(0x6300, 1)] = self.setpoint

    def set_spool_actual(self, spool: float) -> None:
        v = round(spool * pdo.SETPOINT_100_PERCENT)
        self.live[(0x6301, 1)] = max(pdo.I16_MIN, min(pdo.I16_MAX, v))

    # -- what the plant gets -------------------------------------------------------------------------
    def applied_current_A(self) -> float:
        s = self.dsm.state
        if s == ValveState.ACTIVE:
            return pdo.current_from_setpoint(self.setpoint, self.rated_current_A)
        if s in (ValveState.HOLD, ValveState.FAULT_HOLD):
            return pdo.current_from_setpoint(int(self.value(0x6314, 1)), self.rated_current_A)
        return self.failsafe_current_A

    def describe(self) -> dict:
        d = super().describe()
        node, timeout = self.heartbeat_consumer
        d.update(state=self.dsm.state.name, statusword=f"0x{self.dsm.statusword:04X}", setpoint=self.setpoint,
                 rpdo_deadline_ms=self.rpdo_deadline_ms, heartbeat_consumer={"node": node, "timeout_ms": timeout},
                 fault_code=f"0x{self.fault_code:04X}", rpdo_cob_id=self.rpdo.cob_id,
                 rpdo_transmission=self.rpdo.transmission, failsafe=cia408.is_fault(self.dsm.statusword))
        return d


class PositionNode(_SensorMixin, EmulatedNode):
    PROFILE = 406

    def __init__(self, node_id: int, send: Send, plant_resolution_m: float, period_s: float,
                 step_nm: int | None = None, axis: str = "", eds: Path = POSITION_EDS) -> None:
        super().__init__(node_id, eds, send, axis, "position")
        self.plant_resolution_m = plant_resolution_m
        self.step_nm = int(step_nm if step_nm is not None else round(plant_resolution_m * 1e9))
        self.store[(0x6005, 1)] = self.step_nm.to_bytes(4, "little")
        self.period_s = period_s
        self._prev_counts: int | None = None
        self._ok = True
        self.counters.update(samples=0)

    def sample(self, plant_counts: int, valid: bool) -> None:
        """The plant's quantised position (counts of ``plant_resolution_m``) into this sensor's steps."""
        counts = round(plant_counts * self.plant_resolution_m * 1e9 / self.step_nm)
        counts = max(pdo.I32_MIN, min(pdo.I32_MAX, counts))
        vel_step = int(self.value(0x6005, 2)) or 1
        if self._prev_counts is not None and valid:
            speed = (counts - self._prev_counts) * self.step_nm * 1e-3 / self.period_s / vel_step  # um/s / step
            speed = max(pdo.I16_MIN, min(pdo.I16_MAX, round(speed)))
        else:
            speed = 0
        self._prev_counts = counts if valid else None
        live = self.live
        live[(0x6020, 1)] = counts
        live[(0x6030, 1)] = speed
        live[(0x6400, 1)] = 0 if valid else pdo.AREA_OUT_OF_RANGE
        live[(0x6503, 0)] = 0 if valid else 0x0001
        self.counters["samples"] += 1
        self._report(valid)


class PressureNode(_SensorMixin, EmulatedNode):
    PROFILE = 404

    def __init__(self, node_id: int, send: Send, plant_calibration: AxisCalibration, axis: str = "",
                 role: str = "p_head", full_scale_Pa: float = 25e6, eds: Path = PRESSURE_EDS) -> None:
        super().__init__(node_id, eds, send, axis, role)
        self.plant_calibration = plant_calibration
        self.full_scale_Pa = float(full_scale_Pa)  # measuring range: above it, positive overload
        self._ok = True
        self.counters.update(samples=0)

    def sample(self, adc_counts: int, valid: bool) -> None:
        """The transmitter's ADC counts (the plant's sensor model) into the process value objects."""
        p_Pa = self.plant_calibration.pressure_Pa(adc_counts)
        unit_Pa = _UNIT_PA.get(int(self.value(0x6131, 1)), 1e5)
        decimals = int(self.value(0x6132, 1))
        pv = p_Pa / unit_Pa
        scaled = round(pv * 10**decimals)
        status = 0 if valid else pdo.AI_STATUS_NOT_VALID
        if p_Pa > self.full_scale_Pa:
            status |= pdo.AI_STATUS_POSITIVE_OVERLOAD
        elif p_Pa < -0.05 * self.full_scale_Pa:
            status |= pdo.AI_STATUS_NEGATIVE_OVERLOAD
        live = self.live
        live[(0x6148, 1)] = 0.0
        live[(0x6149, 1)] = self.full_scale_Pa / unit_Pa  # the span in the PV unit
        live[(0x6130, 1)] = pv
        live[(0x9130, 1)] = max(pdo.I32_MIN, min(pdo.I32_MAX, scaled))
        live[(0x7130, 1)] = max(pdo.I16_MIN, min(pdo.I16_MAX, scaled))
        live[(0x6150, 1)] = status
        self.counters["samples"] += 1
        self._report(valid)


__all__ = ["PdoConfig", "PositionNode", "PressureNode", "ValveNode"]
