"""Both faces of the emulator (UDP and CANopen) answer the same control commands through one
dispatcher (``plant_emulator/control_commands.py``), with one ``inject(kind, axis, device, **args)``.

Each face runs as its own process on 127.0.0.1 (lockstep, so it only steps when asked).
"""

from __future__ import annotations

import pytest

from plant_emulator.control_channel import ControlError, request
from plant_emulator.process import can_emulator_process, emulator_process

pytestmark = pytest.mark.timeout(60)


@pytest.fixture(params=["udp", "can"], scope="module", name="face")
def _face(request):
    if request.param == "udp":
        with emulator_process(["x", "y"], seed=1, lockstep=True) as emu:
            yield request.param, emu.host, emu.port
    else:
        with can_emulator_process(["x", "y"], seed=1, lockstep=True) as emu:
            yield request.param, emu.host, emu.control_port


def test_the_common_commands_answer_alike_on_both_faces(face):
    name, host, port = face
    assert request(host, port, "ping")["pong"] is True and isinstance(request(host, port, "ping")["t_ns"], int)
    info = request(host, port, "info")
    assert info["axes"] == ["x", "y"] and info["lockstep"] is True
    st = request(host, port, "status")
    assert st["axes"] == ["x", "y"] and "faults" in st
    with pytest.raises(ControlError, match="unknown control command 'warp'"):
        request(host, port, "warp")


def test_fault_and_clear_take_the_same_arguments_on_both_faces(face):
    name, host, port = face
    r = request(host, port, "fault", kind="supply_loss", axis="y", pressure_Pa=3.0e6)
    assert r["faults"], r  # the plant fault shows on either face
    assert "supply_loss" in repr(r["faults"])
    r = request(host, port, "clear", axis="y")
    assert "supply_loss" not in repr(r["faults"]), r
    with pytest.raises(ControlError, match="unknown fault kind"):
        request(host, port, "fault", kind="gremlins", axis="x")
    with pytest.raises(ControlError, match="unknown axis"):
        request(host, port, "fault", kind="dropout", axis="z")


def test_a_face_keeps_its_own_devices_and_extra_commands(face):
    name, host, port = face
    if name == "can":
        node_id = request(host, port, "info")["nodes"]["x"]["position"]
        node = request(host, port, "node", node_id=node_id)
        assert (node["node_id"], node["axis"], node["role"]) == (node_id, "x", "position"), node
        r = request(host, port, "fault", kind="pdo_stop", axis="x", device="position")
        assert r["faults"]["can"]["pdo_stopped"], r  # the device argument reached the face
        r = request(host, port, "clear", axis="x", device="position")
        assert not r["faults"]["can"]["pdo_stopped"], r
    else:
        with pytest.raises(ControlError, match="unknown control command 'node'"):
            request(host, port, "node", node_id=1)
