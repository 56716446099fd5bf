"""The CiA 408 valve state machine: the device side (emulator) and what the backend makes of it."""

from __future__ import annotations

import pytest

from hal import ValveCommand
from hal.canopen import cia408
from hal.canopen.cia408 import ValveState
from plant_emulator.can_face.harness import InProcessCan
from plant_emulator.can_face.valve_dsm import ValveDsm

D, H, M, R = cia408.CW_D, cia408.CW_H, cia408.CW_M, cia408.CW_R


def test_status_word_bits_name_the_states():
    # RMHD: R ready, M active, H hold, D disabled (Moog ACV manual, CiA 408)
    assert cia408.state_of(0b1111) == ValveState.ACTIVE
    assert cia408.state_of(0b1011) == ValveState.HOLD
    assert cia408.state_of(0b1001) == ValveState.DISABLED
    assert cia408.state_of(0b1000) == ValveState.INIT
    assert cia408.state_of(0x0100 | 0b0011) == ValveState.FAULT_HOLD  # upper bits are not the state
    assert cia408.state_of(0b1101) is None
    assert cia408.is_fault(0b0001) and cia408.is_fault(0b0111) and not cia408.is_fault(0b1111)
    assert not cia408.is_fault(0b0000)  # NOT_READY / FAULT_INIT cannot be told apart: not claimed as a fault


def test_one_control_word_makes_every_transition():
    dsm = ValveDsm()
    assert dsm.state == ValveState.INIT
    assert dsm.on_controlword(D | H | M) == ValveState.ACTIVE  # INIT -> DISABLED -> HOLD -> ACTIVE at once
    assert dsm.on_controlword(D | H) == ValveState.HOLD
    assert dsm.on_controlword(D | M) == ValveState.DISABLED  # M without H: not even HOLD
    assert dsm.on_controlword(0) == ValveState.INIT
    assert dsm.statusword == 0b1000


def test_fault_reaction_then_reset_by_rising_edge_only():
    dsm = ValveDsm()
    dsm.on_controlword(D | H | M)
    assert dsm.fault() is True and dsm.state == ValveState.FAULT_REACTION
    assert dsm.fault() is False  # already reacting: one reaction, one EMCY
    assert dsm.on_controlword(D | H | M) == ValveState.FAULT_REACTION  # the reaction completes first
    dsm.complete_reaction()
    assert dsm.state == ValveState.FAULT_DISABLED  # this amplifier: spool to fail-safe
    assert dsm.on_controlword(D | H | M) == ValveState.FAULT_DISABLED  # never raised by the level
    assert dsm.on_controlword(D | H | M | R) == ValveState.ACTIVE  # R rising edge: reset, then the level
    dsm.fault()
    dsm.complete_reaction()
    assert dsm.on_controlword(D | H | M | R) == ValveState.FAULT_DISABLED  # R still high: no new edge
    dsm.on_controlword(D | H | M)
    assert dsm.on_controlword(D | R) == ValveState.DISABLED  # reset to the control word's level
    assert dsm.resets == 2 and dsm.faults == 2


def test_fault_hold_drops_to_fault_disabled_when_hold_is_cleared():
    dsm = ValveDsm()
    dsm.state = ValveState.FAULT_HOLD
    assert dsm.on_controlword(D | H) == ValveState.FAULT_HOLD
    assert dsm.on_controlword(D) == ValveState.FAULT_DISABLED  # TR15
    assert dsm.on_controlword(D | H | M) == ValveState.FAULT_DISABLED


def test_master_control_words():
    assert cia408.target_controlword(True) == 0x0007
    assert cia408.target_controlword(False) == 0x0003  # HOLD by default
    assert cia408.target_controlword(False, ValveState.DISABLED) == 0x0001


@pytest.mark.parametrize("inactive, state", [("hold", "HOLD"), ("disabled", "DISABLED")])
def test_backend_drives_the_valve_states(inactive, state):
    with InProcessCan(["x"], lockstep=True) as rig:
        b = rig.backend(inactive_state=inactive)

        def valve():
            return rig.call(lambda f: (f.valves[0].dsm.state.name, f.applied_A[0]))

        assert valve()[0] == "INIT"  # nothing sent to the valve until the first write()
        b.write([ValveCommand("x", 0.010, enable=True)])
        name, current = valve()
        assert name == "ACTIVE"
        assert current == pytest.approx(0.010, abs=0.0357 / 16384)
        b.write([ValveCommand("x", 0.010, enable=False)])
        name, current = valve()
        assert name == state and current == 0.0  # hold setpoint 0 / fail-safe current 0
        b.write([ValveCommand("x", 0.010, enable=True)])
        b.safe()  # lockstep: latched, acts at the next SYNC
        b.write([ValveCommand("x", 0.0, enable=False)])
        assert valve()[0] == state


def test_backend_resets_a_faulted_valve_on_the_enable_edge_only():
    with InProcessCan(["x"], lockstep=True) as rig:
        b = rig.backend()
        on = [ValveCommand("x", 0.002, enable=True)]
        b.write(on)
        rig.call(lambda f: f.inject("valve_fault", "x", code=0x5000))
        for _ in range(12):  # the status TPDO comes every 10th SYNC
            b.write(on)
            b.read()
        s = b.read()[0]
        assert s.valve_failsafe and "FAULT_DISABLED" in s.device_fault
        assert rig.call(lambda f: f.valves[0].dsm.state) == ValveState.FAULT_DISABLED  # enable held: no reset
        b.write([ValveCommand("x", 0.0, enable=False)])
        b.write(on)  # rising edge of enable: one R edge (0x000F)
        assert rig.call(lambda f: (f.valves[0].dsm.state, f.valves[0].dsm.resets)) == (ValveState.ACTIVE, 1)
