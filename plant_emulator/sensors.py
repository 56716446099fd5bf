"""Sensors: Temposonics position (quantised), pressure transducers through 200 Hz RC filters into a
12-bit ADC with noise. Raw units relate to SI exactly through ``hal.AxisCalibration``.

The RC filters' states are part of the ODE state (integrated with the plant); this module converts the
sampled values to counts. Noise: Gaussian at the transducer (before the ADC), 1-sigma
``pressure_noise_counts`` counts (0.5 LSB default), drawn in blocks from a seeded numpy Generator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hal.calibration import AxisCalibration


@dataclass(slots=True)
class Measurement:
    """One sample of an axis's devices in raw units (preallocated, updated in place)."""

    position_counts: int = 0
    p_head_counts: int = 0
    p_rod_counts: int = 0
    position_valid: bool = False
    p_head_valid: bool = False
    p_rod_valid: bool = False


def rc_filter_rate_rad_s(cutoff_Hz: float) -> float:
    """1/tau of a first-order RC low-pass with the given -3 dB frequency."""
    return 2.0 * math.pi * cutoff_Hz


def adc_counts(p_Pa: float, calibration: AxisCalibration) -> int:
    """Ideal converter: ``calibration.pressure_counts`` (rounded, clipped to 0..span)."""
    return calibration.pressure_counts(p_Pa)


class SensorModel:
    """Turns the sampled truth (position, filtered pressures) into counts and validity flags."""

    _BLOCK = 4096

    def __init__(self, calibration: AxisCalibration, noise_counts: float, rng: np.random.Generator,
                 stroke_m: float) -> None:
        self.calibration = calibration
        self._noise_Pa = noise_counts * calibration.pressure_full_scale_Pa / calibration.pressure_span_counts
        self._rng = rng
        self._buf: list[float] = []
        self._i = 0
        span_m = stroke_m + 0.05  # the rod's measuring range with some margin
        self._pos_min = calibration.position_counts(-0.05)
        self._pos_max = calibration.position_counts(span_m)
        self.measurement = Measurement()

    def _noise(self) -> float:
        i = self._i
        if i >= len(self._buf):
            self._buf = (self._rng.standard_normal(self._BLOCK) * self._noise_Pa).tolist()
            i = 0
        self._i = i + 1
        return self._buf[i]

    def measure(self, position_m: float, p_head_filtered_Pa: float, p_rod_filtered_Pa: float) -> Measurement:
        cal = self.calibration
        m = self.measurement
        c = cal.position_counts(position_m)
        m.position_counts = c
        m.position_valid = self._pos_min <= c <= self._pos_max
        if self._noise_Pa > 0.0:
            ch = cal.pressure_counts(p_head_filtered_Pa + self._noise())
            cr = cal.pressure_counts(p_rod_filtered_Pa + self._noise())
        else:
            ch = cal.pressure_counts(p_head_filtered_Pa)
            cr = cal.pressure_counts(p_rod_filtered_Pa)
        span = cal.pressure_span_counts
        m.p_head_counts = ch
        m.p_rod_counts = cr
        m.p_head_valid = ch < span  # the top rail means over range
        m.p_rod_valid = cr < span
        return m
