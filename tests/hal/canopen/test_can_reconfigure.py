"""A rebooted device's re-configuration (``hal/canopen/reconfigure.py``), step by step, without a bus:
the requests it sends, and how each kind of answer (or none) ends it."""

from __future__ import annotations

import struct

from hal.canopen.reconfigure import Reconfigure
from hal.canopen.sdo import ABORT_OBJECT_DOES_NOT_EXIST, ABORT_READ_ONLY
from hal.canopen.startup import READ, SET, WRITE, SdoStep

_WRITE = SdoStep(WRITE, 0x1017, 0, "H", 50, "heartbeat 50 ms")
_READ = SdoStep(READ, 0x6005, 1, "I", what="position step", key="position_step_nm")


def _abort(step: SdoStep, code: int) -> bytes:
    return struct.pack("<BHBI", 0x80, step.index, step.subindex, code)


def _download_ok(step: SdoStep) -> bytes:
    return struct.pack("<BHB", 0x60, step.index, step.subindex) + bytes(4)


def _upload(step: SdoStep, value: int) -> bytes:
    return struct.pack("<BHBI", 0x43, step.index, step.subindex, value)  # expedited, 4 bytes


def _job(*steps: SdoStep, expected=None) -> Reconfigure:
    return Reconfigure("x position sensor (node 2)", 2, steps, expected or {}, timeout_s=0.05)


def test_the_plan_runs_one_request_at_a_time_and_the_values_must_read_as_at_start_up():
    job = _job(_WRITE, _READ, expected={"position_step_nm": 1000})
    req = job.step(0.0)
    assert req == struct.pack("<BHBH", 0x2B, 0x1017, 0, 50) + bytes(2)  # expedited download, 2 bytes
    assert job.step(0.01) is None  # waiting for the answer
    job.on_response(_download_ok(_WRITE))
    assert job.step(0.02) == struct.pack("<BHB", 0x40, 0x6005, 1) + bytes(4)
    job.on_response(_upload(_READ, 1000))
    assert job.step(0.03) is None and job.done and not job.failed


def test_another_value_than_at_start_up_fails_it():
    job = _job(_READ, expected={"position_step_nm": 1000})
    job.step(0.0)
    job.on_response(_upload(_READ, 500))
    job.step(0.01)
    assert not job.done and job.error == ("position_step_nm reads 500 after the reboot, 1000 at start-up: "
                                          "not the same device or not the same settings")


def test_an_abort_fails_it_with_the_abort_named():
    job = _job(_WRITE)
    job.step(0.0)
    job.on_response(_abort(_WRITE, ABORT_OBJECT_DOES_NOT_EXIST))
    assert job.error == "heartbeat 50 ms: SDO abort 0x06020000 (Object does not exist)"


def test_no_answer_within_the_time_out_fails_it():
    job = _job(_WRITE)
    job.step(0.0)
    assert job.step(0.05) is None and not job.failed  # at the deadline: still waiting
    assert job.step(0.051) is None and job.error == "no SDO response within 50 ms"


def test_a_read_only_set_reads_the_object_and_compares():
    step = SdoStep(SET, 0x6005, 1, "I", 1000, "position step 1000 nm")
    job = _job(step)
    job.step(0.0)
    job.on_response(_abort(step, ABORT_READ_ONLY))
    assert not job.failed and job.step(0.01) == struct.pack("<BHB", 0x40, 0x6005, 1) + bytes(4)
    job.on_response(_upload(step, 999))
    assert job.error == "position step 1000 nm: device has 999, expected 1000"
