"""One controller's run of the paper's experiment: its recording and its eq. 33 metrics.

Below ``compare`` (which makes these runs) and ``plots`` (which draws them), so the two need not
import each other.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from daemon.control.controllers import ControllerKind
from daemon.control.metrics import TrackingMetrics
from daemon.experiments.offline import zero_phase_derivative
from daemon.experiments.record import Recording


@dataclass(frozen=True, slots=True)
class ControllerRun:
    kind: ControllerKind
    recording: Recording
    metrics: TrackingMetrics


def velocity_of(rec: Recording, dt_s: float) -> np.ndarray:
    """The velocity the metrics compare with v_d: the plant's true one where the backend has it;
    otherwise the paper's off-line differentiator of the measured position, on the samples' own
    time base when the recording knows it (real time, ``Recording.sample_dt_s``)."""
    v = rec["true_v"]
    if np.all(np.isfinite(v)):
        return v
    if rec.sample_dt_s is not None:
        return sample_timed_derivative(rec["t"], rec["x"], rec.sample_dt_s, dt_s)
    return zero_phase_derivative(rec["x"], dt_s)


def sample_timed_derivative(t_s: np.ndarray, x_m: np.ndarray, sample_dt_s: np.ndarray, dt_s: float) -> np.ndarray:
    """The off-line differentiator on the samples' times, read back at each row's sample.

    In real time the rows are ticks, not samples: a tick without a new sample repeats the last
    position (``sample_dt_s`` 0) and a stalled loop skips ticks, so the rows' positions on a uniform
    grid read a 2-count step after every gap as a burst of speed (up to twice the RMS error of the
    law itself, measured). The sample instants follow from the observer's measured intervals (the
    emulator's clock, uncapped); the positions are resampled onto a uniform grid there,
    differentiated, and each row gets the derivative at its own sample's instant.
    """
    fresh = np.nonzero(sample_dt_s > 0.0)[0]
    if len(fresh) < 3:
        return zero_phase_derivative(x_m, dt_s)
    ts = t_s[fresh[0]] + np.concatenate(([0.0], np.cumsum(sample_dt_s[fresh[1:]])))
    grid = np.arange(ts[0], ts[-1] + 0.5 * dt_s, dt_s)
    vg = zero_phase_derivative(np.interp(grid, ts, x_m[fresh]), dt_s)
    last = np.maximum.accumulate(np.where(sample_dt_s > 0.0, np.arange(len(x_m)), fresh[0]))
    return np.interp(np.interp(last, fresh, ts), grid, vg)
