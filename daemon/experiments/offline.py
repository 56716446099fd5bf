"""Off-line signal processing for recorded runs (numpy; never on the per-tick path)."""

from __future__ import annotations

import numpy as np


def zero_phase_derivative(x: np.ndarray, dt_s: float, cutoff_hz: float = 40.0) -> np.ndarray:
    """Delay-free low-pass differentiator (the paper's off-line filter, section V-A).

    Central difference, then a forward-backward (zero-phase) moving-average pair sized to the
    cutoff, so the derivative of a recorded signal has no lag to bias the metrics.
    """
    v = np.gradient(x, dt_s)
    n = max(1, int(round(1.0 / (cutoff_hz * dt_s))))
    if n == 1:
        return v
    k = np.ones(n) / n
    pad = n
    vp = np.pad(v, pad, mode="edge")
    vp = np.convolve(vp, k, mode="same")
    vp = np.convolve(vp[::-1], k, mode="same")[::-1]
    return vp[pad:-pad]
