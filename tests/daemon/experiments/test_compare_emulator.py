"""The compare experiment through the emulator PROCESS (lockstep, loopback) against ``embedded``.

What differs between the two paths: the wire carries the valve current as a signed integer number
of microamps (``hal.wire`` COMMAND ``current_uA``), so every command reaching the emulator's plant
is rounded to 1 uA (error <= 0.5 uA), while ``embedded`` steps the plant with the float; and the
emulator's clock is ``step * period_ns * 1e-9`` where ``embedded`` sums ``dt`` (differences ~1e-14 s,
which only touch the reference trajectory at that level). Everything else (seeds, initial state,
the sequence of commands) is the same, so:

- with the embedded plant fed the same 1 uA-rounded currents and the same clock, the recordings
  are bit-identical (``test_emulator_process_is_the_embedded_plant_bit_for_bit``);
- unrounded, the 0.5 uA perturbation grows into position-count flips (first at sample ~305) and the
  PD figures differ by ~0.2 % (measured: RMS position 41.800 vs 41.873 um, velocity 3.6180 vs
  3.6185 mm/s). The test asserts 1 % on the RMS figures (5x margin) and the same lag. The AFC is far
  more sensitive to the same perturbation (~15 % on RMS position on this config), so it is checked
  only bit-for-bit with the rounded currents, not against the unrounded embedded run.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

from daemon.config import load_config
from daemon.control.controllers import ControllerKind
from daemon.experiments import compare as C
from plant_emulator import embedded
from plant_emulator.embedded import EmbeddedBackend

pytestmark = pytest.mark.timeout(30)

RTOL_RMS = 0.01
KEYS = ("t", "x", "x_d", "v_d", "current", "true_x", "true_v")


@pytest.fixture(scope="module")
def cfg():
    return load_config(None)


def assert_gone(procs):
    assert procs, "run_one did not start an emulator process"
    for p in procs:
        assert p.proc.poll() is not None, f"emulator pid {p.pid} still running"
        with pytest.raises(ProcessLookupError):
            os.kill(p.pid, 0)  # reaped: no such process (not even a zombie)


def test_pd_through_emulator_process_matches_embedded(cfg, started_emulators):
    emu = C.run_one(cfg, ControllerKind.PD, "emulator")
    assert_gone(started_emulators)
    emb = C.run_one(cfg, ControllerKind.PD, "embedded")
    # ground truth came over TRUTH frames, and is of the same instant as the measurement
    assert np.all(np.isfinite(emu.recording["true_v"]))
    assert np.max(np.abs(emu.recording["true_x"] - emu.recording["x"])) < 2 * 25e-6
    a, b = emu.metrics.as_dict(), emb.metrics.as_dict()
    assert a["lag_s"] == pytest.approx(b["lag_s"], abs=1e-9)
    for k in ("rms_position_m", "rms_velocity_m_per_s", "rms_position_unshifted_m",
              "rms_velocity_unshifted_m_per_s"):
        assert a[k] == pytest.approx(b[k], rel=RTOL_RMS), k
    assert a["max_abs_position_error_m"] == pytest.approx(b["max_abs_position_error_m"], abs=2 * 25e-6)
    assert a["peak_current_A"] == pytest.approx(b["peak_current_A"], abs=1e-4)


def test_emulator_process_is_the_embedded_plant_bit_for_bit(cfg, started_emulators, monkeypatch):
    emu = C.run_one(cfg, ControllerKind.AFC, "emulator")
    assert_gone(started_emulators)

    write, fill = EmbeddedBackend.write, embedded.fill_sample

    def wire_write(self, commands):  # what hal.wire does to the current: integer microamps
        for c in commands:
            c.current_A = round(c.current_A * 1e6) * 1e-6
        write(self, commands)

    def wire_fill(plant, sample):  # the emulator's lockstep clock: step * period_ns, in ns
        fill(plant, sample)
        sample.t_s = round(plant.time_s / plant.sample_period_s) * round(plant.sample_period_s * 1e9) * 1e-9

    monkeypatch.setattr(EmbeddedBackend, "write", wire_write)
    monkeypatch.setattr(embedded, "fill_sample", wire_fill)  # the backend looks it up at each read
    emb = C.run_one(cfg, ControllerKind.AFC, "embedded")
    for k in KEYS:
        np.testing.assert_array_equal(emu.recording[k], emb.recording[k], err_msg=k)
    assert emu.metrics.as_dict() == emb.metrics.as_dict()


def test_process_is_killed_when_the_run_fails(cfg, started_emulators, monkeypatch):
    def boom(*a, **k):
        raise RuntimeError("boom")

    monkeypatch.setattr(C, "run_move", boom)
    with pytest.raises(RuntimeError, match="boom"):
        C.run_one(cfg, ControllerKind.PD, "emulator")
    assert_gone(started_emulators)
