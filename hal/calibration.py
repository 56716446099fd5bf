"""Raw device units to SI, shared by every backend that sees raw units (emulator, CAN).

Position: a magnetostrictive sensor reports an integer count of its resolution from its own zero;
``position_m = position_offset_m + counts * position_resolution_m``.
Pressure: a gauge transducer with a linear span into an ADC (or a CiA 404 process value);
``p_Pa = (counts - zero_counts) * full_scale_Pa / (span_counts)``.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class AxisCalibration:
    position_resolution_m: float = 25e-6  # Temposonics, paper section II: 0.025 mm
    position_offset_m: float = 0.0
    pressure_full_scale_Pa: float = 20.0e6  # gauge transducer span
    pressure_zero_counts: int = 0
    pressure_span_counts: int = 4095  # 12-bit ADC, paper section II
    position_min_counts: int = -(2**31)
    position_max_counts: int = 2**31 - 1

    def position_m(self, counts: int) -> float:
        return self.position_offset_m + counts * self.position_resolution_m

    def position_counts(self, position_m: float) -> int:
        return round((position_m - self.position_offset_m) / self.position_resolution_m)

    def pressure_Pa(self, counts: int) -> float:
        return (counts - self.pressure_zero_counts) * (self.pressure_full_scale_Pa / self.pressure_span_counts)

    def pressure_counts(self, p_Pa: float) -> int:
        """Ideal converter (no noise, clipped to the converter's range)."""
        c = round(self.pressure_zero_counts + p_Pa * self.pressure_span_counts / self.pressure_full_scale_Pa)
        return min(max(c, 0), self.pressure_span_counts)
