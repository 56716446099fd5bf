"""PDO codecs against worked frames, the bus-load arithmetic, and the backend's option checks."""

from __future__ import annotations

import math
import struct

import pytest

from hal.canopen import busload, options, pdo
from hal.canopen import protocol as P
from hal.errors import HalConfigError


# -- worked frames -------------------------------------------------------------------------------
def test_valve_rpdo_worked_frame():
    layout = pdo.valve_rpdo_layout()
    # 10 mA of a 35.7 mA valve: 10 / 35.7 * 16384 = 4589.3 -> 4589 = 0x11ED; control word ACTIVE 0x0007.
    sp = pdo.setpoint_from_current(0.010, 0.0357)
    assert sp == 4589
    assert layout.encode(0x0007, sp) == bytes([0x07, 0x00, 0xED, 0x11])
    # -5 mA: -2294.7 -> -2295 = 0xF709 two's complement, little-endian 09 F7; HOLD 0x0003.
    assert layout.encode(0x0003, pdo.setpoint_from_current(-0.005, 0.0357)) == bytes([0x03, 0x00, 0x09, 0xF7])
    assert layout.mapping_values == (0x60400010, 0x63000110)
    assert layout.dlc == 4


def test_setpoint_scaling_and_saturation():
    assert pdo.setpoint_from_current(0.0357, 0.0357) == pdo.SETPOINT_100_PERCENT  # 100 % = 16384 (CiA 408)
    assert pdo.setpoint_from_current(1.0, 0.0357) == 32767  # saturates at INT16, does not wrap
    assert pdo.setpoint_from_current(-1.0, 0.0357) == -32768
    sp = pdo.setpoint_from_current(0.0123, 0.0357)
    assert abs(pdo.current_from_setpoint(sp, 0.0357) - 0.0123) <= 0.5 * 0.0357 / 16384


def test_position_tpdo_worked_frames():
    layout = pdo.position_tpdo_layout()
    # 150 mm at 25 um = 6000 counts = 0x00001770, work area state 0 -> 70 17 00 00 00
    frame = bytes([0x70, 0x17, 0x00, 0x00, 0x00])
    assert layout.decode(frame) == (6000, 0)
    # -3 counts (just below the sensor's zero), out of range (no magnet): FD FF FF FF 01
    assert layout.decode(bytes([0xFD, 0xFF, 0xFF, 0xFF, 0x01])) == (-3, pdo.AREA_OUT_OF_RANGE)
    assert layout.mapping_values == (0x60200120, 0x64000108)
    with_speed = pdo.position_tpdo_layout(velocity=True)
    assert with_speed.dlc == 7 and with_speed.mapping_values == (0x60200120, 0x60300110, 0x64000108)
    assert with_speed.decode(bytes([0x70, 0x17, 0, 0, 0x2C, 0x01, 0])) == (6000, 300, 0)


def test_pressure_tpdo_worked_frames():
    # Danfoss-style default: INT32 0x9130 + status 0x6150: 100000 = 0x000186A0 -> A0 86 01 00 00
    i32 = pdo.pressure_tpdo_layout("int32")
    assert i32.decode(bytes([0xA0, 0x86, 0x01, 0x00, 0x00])) == (100000, 0)
    assert i32.mapping_values == (0x91300120, 0x61500108)
    i16 = pdo.pressure_tpdo_layout("int16")
    assert i16.decode(bytes([0x5D, 0x0C, 0x01])) == (3165, pdo.AI_STATUS_NOT_VALID)
    r32 = pdo.pressure_tpdo_layout("real32")
    value, status = r32.decode(struct.pack("<f", 31.65) + b"\x00")
    assert math.isclose(value, 31.65, rel_tol=1e-7) and status == 0
    with pytest.raises(ValueError):
        pdo.pressure_tpdo_layout("int8")


def test_wrong_length_frames_are_rejected():
    layout = pdo.position_tpdo_layout()
    for n in (0, 4, 6, 8):
        with pytest.raises(pdo.PdoLengthError):
            layout.decode(bytes(n))


def test_layout_refuses_more_than_a_frame():
    with pytest.raises(ValueError):
        pdo.PdoLayout([pdo.POSITION_VALUE, pdo.POSITION_VALUE, pdo.SPEED_VALUE])  # 10 bytes


# -- bus load ------------------------------------------------------------------------------------
def test_frame_bits_worst_case_stuffing():
    # Davis et al. 2007: 8n + 47 + floor((34 + 8n - 1) / 4) bits (standard ids, interframe space included)
    assert busload.frame_bits(0) == 55
    assert busload.frame_bits(8) == 135
    assert [busload.frame_bits(n) for n in range(9)] == [8 * n + 47 + (33 + 8 * n) // 4 for n in range(9)]
    assert busload.frame_bits(8, worst_case=False) == 111
    assert busload.frame_bits(8, extended=True) == 8 * 8 + 67 + (53 + 64) // 4
    with pytest.raises(ValueError):
        busload.frame_bits(9)


def test_configured_bus_load_counts_every_cyclic_frame():
    cfg = options.resolve({"interface": "virtual", "heartbeat_ms": 50}, ["x", "y"], 1e-3)
    # Per ms: SYNC (0 B), per axis RPDO1 (4 B), position (5 B), 2 pressures (3 B), valve status every 10 ms (4 B);
    # 9 heartbeats (1 B) every 50 ms.
    bits = busload.frame_bits
    expect = (1000 * bits(0) + 2 * 1000 * (bits(4) + bits(5) + 2 * bits(3)) + 2 * 100 * bits(4)
              + 9 * 20 * bits(1))
    assert cfg.load.worst_bits_per_s == pytest.approx(expect)
    assert cfg.load.worst_fraction == pytest.approx(expect / 1e6)
    assert cfg.load.best_fraction < cfg.load.worst_fraction < 1.0


def test_bus_load_over_the_bitrate_is_a_config_error():
    with pytest.raises(HalConfigError, match=r"hal\.options\.bitrate"):
        options.resolve({"interface": "virtual", "bitrate": 500_000}, ["x", "y"], 1e-3)


# -- options -------------------------------------------------------------------------------------
def test_default_node_map_and_cob_ids():
    cfg = options.resolve({"interface": "virtual"}, ["x", "y"], 1e-3)
    ids = {(d.axis, d.role): d.node_id for d in cfg.devices}
    assert ids == {("x", "valve"): 1, ("x", "position"): 2, ("x", "p_head"): 3, ("x", "p_rod"): 4,
                   ("y", "valve"): 5, ("y", "position"): 6, ("y", "p_head"): 7, ("y", "p_rod"): 8}
    v = cfg.device("y", "valve")
    assert v.rpdo_cob_id == P.RPDO1_BASE + 5 and v.tpdo_cob_id == P.TPDO1_BASE + 5
    assert cfg.calibrations[0].pressure_Pa(3165) == pytest.approx(3.165e6)  # 0.01 bar steps


@pytest.mark.parametrize("opts, where", [
    ({"bogus": 1}, "hal.options.bogus"),
    ({"axes": {"x": {"valve": {"nodeid": 3}}}}, "hal.options.axes.x.valve.nodeid"),
    ({"axes": {"z": {}}}, "hal.options.axes: unknown axis"),
    ({"axes": {"x": {"position": {"node_id": 1}}}}, "hal.options.axes.x.position.node_id"),
    ({"axes": {"y": {"p_rod": {"tpdo_cob_id": 0x181}}}}, "hal.options.axes.y.p_rod.tpdo_cob_id"),
    ({"axes": {"x": {"p_head": {"decimal_digits": 3}}}}, "hal.options.axes.x.p_head"),
    ({"axes": {"x": {"p_head": {"decimal_digits": 3, "format": "int32"}}}}, "hal.options.axes.x.p_head and"),
    ({"lockstep": True, "sensor_transmission": "event"}, "hal.options.axes.x.position.transmission"),
    ({"interface": "socketcand"}, "hal.options.host"),
    ({"master_node_id": 200}, "hal.options.master_node_id"),
    ({"lockstep": True}, "hal.options.lockstep_timeout_ms (100) must be below hal.options.valve_rpdo_timeout_ms"),
])
def test_bad_options_name_the_option(opts, where):
    with pytest.raises(HalConfigError) as exc:
        options.resolve({"interface": "virtual", **opts}, ["x", "y"], 1e-3)
    assert where in str(exc.value)


def test_stale_cycles_round_up():
    o = options.parse({"pdo_timeout_ms": 4.5})
    assert options.pdo_timeout_cycles(o, 1e-3) == 5
    assert options.pdo_timeout_cycles(options.parse({"pdo_timeout_ms": 3.0}), 1e-3) == 3


def test_hardware_example_config_is_a_valid_can_configuration():
    import tomllib
    from pathlib import Path

    path = Path(__file__).resolve().parents[3] / "config" / "hardware.example.toml"
    doc = tomllib.loads(path.read_text())
    assert doc["hal"]["backend"] == "can"
    cfg = options.resolve(doc["hal"]["options"], list(doc["axes"]), doc["sample_period_s"])
    assert {(d.axis, d.role): d.node_id for d in cfg.devices}[("y", "p_rod")] == 8
    assert cfg.load.worst_fraction < 0.9  # leaves room for SDO, EMCY and error recovery
    assert cfg.calibrations[0].position_resolution_m == 25e-6
