"""Start-up: the EDS files, the SDO sequence the backend runs against the emulated devices, its checks."""

from __future__ import annotations

from pathlib import Path

import pytest
from canopen.objectdictionary import import_od

from hal.canopen import pdo, startup
from hal.canopen import protocol as P
from hal.canopen.options import resolve
from hal.canopen.sdo import PumpedSdoClient, SdoAbortedError
from hal.errors import HalOpenError
from plant_emulator.can_face.harness import InProcessCan

CONFIG = Path(__file__).resolve().parents[3] / "config"


@pytest.mark.parametrize("eds, profile, mappable", [
    ("cia408_valve.eds", 408, [pdo.CONTROLWORD, pdo.SPOOL_SETPOINT, pdo.STATUSWORD, pdo.SPOOL_ACTUAL]),
    ("cia406_position.eds", 406, [pdo.POSITION_VALUE, pdo.SPEED_VALUE, pdo.WORK_AREA_STATE]),
    ("cia404_pressure.eds", 404, [pdo.AI_PV_INT16, pdo.AI_PV_INT32, pdo.AI_PV_REAL32, pdo.AI_STATUS]),
])
def test_eds_files_describe_the_mapped_objects(eds, profile, mappable):
    od = import_od(str(CONFIG / eds), 9)
    assert od[0x1000].default & 0xFFFF == profile
    assert od[0x1800][1].default & 0x7FF == 0x180 + 9  # $NODEID resolved
    for entry in mappable:
        var = od[entry.index] if entry.subindex == 0 else od[entry.index][entry.subindex]
        assert var.pdo_mappable, entry
        assert len(var) == entry.dtype.bits and var.data_type == entry.dtype.value, entry
    if profile == 408:
        assert od[0x1400][5].writable and od[0x1016][1].writable  # the valve's own watchdogs are configurable


def _writes(node, index):
    return [(sub, int.from_bytes(data, "little")) for op, i, sub, data in node.sdo_log if op == "write" and i == index]


def test_startup_sequence_against_the_emulated_devices():
    with InProcessCan(["x"], lockstep=True) as rig:
        b = rig.backend(valve_rpdo_timeout_ms=120, heartbeat_ms=40, heartbeat_timeout_ms=120)
        valve, position, p_head, _ = rig.call(lambda f: list(f.nodes))
        # TPDO1 of the position sensor remapped the CiA 301 way: invalidate, clear, entries, count, type, validate
        assert _writes(position, 0x1800) == [(1, 0xC0000182), (2, 1), (1, 0x40000182)]
        assert _writes(position, 0x1A00) == [(0, 0), (1, 0x60200120), (2, 0x64000108), (0, 2)]
        order = [(i, sub) for op, i, sub, _ in position.sdo_log if op == "write" and i in (0x1800, 0x1A00)]
        assert order == [(0x1800, 1), (0x1A00, 0), (0x1A00, 1), (0x1A00, 2), (0x1A00, 0), (0x1800, 2), (0x1800, 1)]
        # the valve: synchronous RPDO with its deadline monitor, the master's heartbeat consumed, bus device mode
        assert _writes(valve, 0x1400) == [(1, 0x80000201), (2, 1), (5, 120), (1, 0x201)]
        assert _writes(valve, 0x1600) == [(0, 0), (1, 0x60400010), (2, 0x63000110), (0, 2)]
        assert _writes(valve, 0x1016) == [(1, (127 << 16) | 120)]
        assert _writes(valve, 0x6042) == [(0, 1)] and _writes(valve, 0x6043) == [(0, 1)]
        assert _writes(valve, 0x1800) == [(1, 0xC0000181), (2, 10), (1, 0x40000181)]  # status every 10th SYNC
        for node in (valve, position, p_head):
            assert _writes(node, 0x1017) == [(0, 40)]
            assert _writes(node, 0x1006) == [(0, 1000)]  # 1 ms cycle
            reads = [(i, sub) for op, i, sub, _ in node.sdo_log if op == "read"]
            assert reads[:4] == [(0x1000, 0), (0x1018, 1), (0x1018, 2), (0x1018, 3)]
        assert _writes(p_head, 0x6131) == [(1, 0x004E0000)] and _writes(p_head, 0x6132) == [(1, 2)]
        assert rig.call(lambda f: [P.STATE_NAMES[n.nmt_state] for n in f.nodes]) == ["OPERATIONAL"] * 4
        assert b.read()[0].valid and b.read()[0].seq >= 0
        assert b.startup_results["x valve (node 1)"]["rated_current_uA"] == 35700


def test_emulated_device_refuses_remapping_a_valid_pdo():
    with InProcessCan(["x"], lockstep=True) as rig:
        b = rig.backend()
        sdo = b._sdo[2]  # the position sensor's SDO client; the tick is not running yet in this test
        b._running_tick = False
        with pytest.raises(SdoAbortedError) as exc:
            sdo.write_int(0x1A00, 1, "I", 0x60300110)  # mapping entry while the PDO is valid
        assert exc.value.code == 0x08000022
        sdo.write_int(0x1800, 1, "I", 0xC0000182)
        sdo.write_int(0x1A00, 0, "B", 0)
        sdo.write_int(0x1A00, 1, "I", 0x60300120)  # speed is 16 bits, not 32
        with pytest.raises(SdoAbortedError) as exc:
            sdo.write_int(0x1A00, 0, "B", 1)
        assert exc.value.code == 0x06040041
        with pytest.raises(SdoAbortedError) as exc:
            sdo.write_int(0x6020, 1, "i", 5)  # the position value is read-only
        assert exc.value.code == 0x06010002


def test_plan_is_data():
    cfg = resolve({"interface": "virtual"}, ["x"], 1e-3)
    steps = startup.plan(cfg.device("x", "p_rod"), cfg)
    assert steps[0].op == startup.EXPECT and steps[0].index == 0x1000 and steps[0].mask == 0xFFFF
    assert any(s.index == 0x1A00 and s.subindex == 1 and s.value == 0x71300110 for s in steps)  # INT16 PV


@pytest.mark.parametrize("overrides, message", [
    ({"axes": {"x": {"valve": {"identity": {"product_code": 0x999}}}}},
     "hal.options.axes.x.valve.identity.product_code"),
    ({"axes": {"x": {"position": {"resolution_m": 5e-6}}}}, "0x6005.01 = 25000 nm"),
    ({"axes": {"x": {"valve": {"rated_current_mA": 40.0}}}}, "rated current 35.7 mA"),
    ({"axes": {"x": {"p_head": {"node_id": 20}}}, "sdo_timeout_ms": 30}, "node id 20"),
])
def test_startup_checks_fail_clearly(overrides, message):
    with InProcessCan(["x"], lockstep=True) as rig:
        with pytest.raises(HalOpenError) as exc:
            rig.backend(**overrides)
        assert message in str(exc.value)


def test_pumped_sdo_client_times_out_without_a_thread():
    import can

    bus = can.Bus(interface="virtual", channel="nobody-here")
    try:
        sdo = PumpedSdoClient(bus, 42, lambda t: bus.recv(t) and None, 0.02)
        with pytest.raises(Exception, match="no SDO response from node 42"):
            sdo.upload(0x1000, 0)
    finally:
        bus.shutdown()
