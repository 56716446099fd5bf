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
    v = rec["true_v"]
    return v if np.all(np.isfinite(v)) else zero_phase_derivative(rec["x"], dt_s)
