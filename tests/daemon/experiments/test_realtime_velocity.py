"""The compare's velocity reference in real time: ticks are not samples.

In real time the recording is the telemetry rows, one per tick: a tick without a new sample repeats
the last position, and a stalled loop skips ticks. The off-line differentiator on the rows read each
gap as a burst of speed (measured on the paper move: 2.16 mm/s RMS velocity error for a run whose
sample-timed figure is 1.04). Here a constant-velocity ramp recorded as a real-time loop records it.
"""

from __future__ import annotations

import numpy as np
import pytest

from daemon.experiments.controller_run import velocity_of
from daemon.experiments.record import Recording

DT = 1e-3
SPEED = 0.18


def _ramp_as_ticks(n=600, stale=(100, 250, 251, 400), skipped=(300, 301, 302, 303, 304, 305)):
    """Samples every 1 ms on the emulator's clock; ticks at their own (late) times; a stale tick repeats
    the last sample, a skipped tick leaves no row."""
    t_rows, x_rows, dts = [], [], []
    last_k = None
    for k in range(n):
        if k in skipped:
            continue
        t_tick = k * DT + 0.0003 * ((k * 7) % 3)  # wake-up jitter: rows are not on a grid either
        if k in stale and last_k is not None:
            t_rows.append(t_tick), x_rows.append(SPEED * last_k * DT), dts.append(0.0)
            continue
        dts.append(DT * (k - last_k) if last_k is not None else DT)
        t_rows.append(t_tick), x_rows.append(SPEED * k * DT)
        last_k = k
    rec = Recording(len(t_rows))
    rec.n = len(t_rows)
    rec.data["t"][:], rec.data["x"][:] = t_rows, x_rows
    rec.sample_dt_s = np.array(dts)
    return rec


def test_velocity_reference_uses_the_samples_time_base():
    rec = _ramp_as_ticks()
    v = velocity_of(rec, DT)
    inner = slice(60, rec.n - 60)  # the differentiator's edges
    assert np.max(np.abs(v[inner] - SPEED)) == pytest.approx(0.0, abs=1e-9)


def test_lockstep_recordings_are_differentiated_as_before():
    rec = _ramp_as_ticks(stale=(), skipped=())
    rec.sample_dt_s = None
    rec.data["t"][:] = np.arange(rec.n) * DT
    v = velocity_of(rec, DT)
    assert np.max(np.abs(v[60:-60] - SPEED)) == pytest.approx(0.0, abs=1e-9)
