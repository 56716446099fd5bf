"""Fault codes: what the supervision detects, each with a stable name and a message template.

The tick records a fault as small ints and floats (code, axis index, two values); the message is
formatted off the tick, from the template here, when the event is logged or published. Codes are
stable: HMIs and the log key on ``name``.
"""

from __future__ import annotations

import enum


class FaultCode(enum.IntEnum):
    NONE = 0
    SENSOR_STALE = 1
    SENSOR_IMPLAUSIBLE = 2
    SOFT_LIMIT = 3
    FOLLOWING_ERROR = 4
    PRESSURE_RANGE = 5
    VALVE_SATURATED = 6
    OVERRUN_STREAK = 7
    HAL_LINK_LOST = 8
    VALVE_FAILSAFE = 9
    HAL_DEVICE = 10
    STARTUP = 11
    POSITION_MOTION_MISMATCH = 12
    # 13 left free for a second plausibility code.
    CONTROL_NONFINITE = 14

    @property
    def label(self) -> str:
        return self.name.lower()


#: Message templates; ``{a}`` and ``{b}`` are the two values the tick recorded (SI units).
_MESSAGES = {
    FaultCode.SENSOR_STALE: "position sensor stale: no new sample for {a_ms:.1f} ms (limit {b_ms:.1f} ms)",
    FaultCode.SENSOR_IMPLAUSIBLE: "position sensor implausible: {detail}",
    FaultCode.SOFT_LIMIT: ("position {a_mm:.3f} mm outside the soft limits by more than the margin "
                           "(limit {b_mm:.3f} mm)"),
    FaultCode.FOLLOWING_ERROR: "following error {a_mm:.3f} mm outside its window of {b_mm:.3f} mm",
    FaultCode.PRESSURE_RANGE: "pressure out of range: {detail}",
    FaultCode.VALVE_SATURATED: "valve current at its limit ({a_mA:.1f} mA) for {b_ms:.0f} ms",
    FaultCode.OVERRUN_STREAK: "{a:.0f} ticks in a row overran their deadline (limit {b:.0f})",
    FaultCode.HAL_LINK_LOST: "HAL link lost: {detail}",
    FaultCode.VALVE_FAILSAFE: "valve amplifier went fail-safe on its own (its command watchdog or a valve fault)",
    FaultCode.HAL_DEVICE: "device fault reported by the HAL: {detail}",
    FaultCode.STARTUP: "no good samples within {a:.1f} s of start-up",
    FaultCode.POSITION_MOTION_MISMATCH: "position does not match the valve's flow: {detail}",
    FaultCode.CONTROL_NONFINITE: "control output not finite: {detail}; the valve got the safe output instead",
}

# Sub-reasons recorded as the ``a`` value for codes whose detail is categorical.
IMPLAUSIBLE_INVALID = 1.0   # the sensor flags its reading invalid (magnet lost, dropout)
IMPLAUSIBLE_JUMP = 2.0      # a jump no real motion can make (b: the jump in m)
IMPLAUSIBLE_RANGE = 3.0     # outside the sensor's measuring range (b: the position in m)
PRESSURE_INVALID_HEAD = 1.0
PRESSURE_INVALID_ROD = 2.0
PRESSURE_OUT_HEAD = 3.0     # b: the head pressure in Pa
PRESSURE_OUT_ROD = 4.0      # b: the rod pressure in Pa
PRESSURE_SUPPLY_LOST = 5.0  # b: p_head + p_rod in Pa
PRESSURE_SETTLING = 6.0     # reset refused: in range for only b s of fresh samples (b < pressure_fault_time_s)
NONFINITE_CURRENT = 1.0     # the valve current the controller computed (b: its value)
NONFINITE_REFERENCE = 2.0   # the reference position it followed (b: its value)
NONFINITE_RAISED = 3.0      # the arithmetic of the control step or the write raised (detail: what)
MISMATCH_FROZEN = 1.0             # b: the signed travel the valve's flow must have caused, in m
MISMATCH_END_STOP_EXTENDED = 2.0  # b: the position the sensor reads, in m
MISMATCH_END_STOP_RETRACTED = 3.0
MISMATCH_RAMP_NO_MOTION = 4.0    # b: the extra current of the breakaway ramp, in A

#: Stated bounds of ``position_motion_mismatch`` (derivation: daemon/runtime/safety.py, "Motion
#: plausibility"; measured by tests/daemon/runtime/test_supervision_motion.py). Detection: from the valve current
#: exceeding the motion threshold (or the sensor freezing while it does) to the valve safe: 12 ms
#: nominal (frozen_time_s + two samples), 50 ms with slack for a loaded machine. True-rod travel until
#: the valve is safe: 9.2 mm at the rod's fastest (0.5 m/s, rated current), stated as 10 mm.
MOTION_MISMATCH_DETECTION_BOUND_S = 0.050
MOTION_MISMATCH_TRAVEL_BOUND_M = 0.010


def _implausible(a: float, b: float) -> str:
    if a == IMPLAUSIBLE_INVALID:
        return "the sensor flags its reading invalid (dropout)"
    if a == IMPLAUSIBLE_JUMP:
        return f"a jump of {b * 1e3:.3f} mm in one sample, faster than any real motion"
    return f"reading {b * 1e3:.3f} mm is outside the measuring range"


def _pressure(a: float, b: float) -> str:
    if a == PRESSURE_INVALID_HEAD:
        return "head-side transducer invalid (open circuit)"
    if a == PRESSURE_INVALID_ROD:
        return "rod-side transducer invalid (open circuit)"
    if a == PRESSURE_OUT_HEAD:
        return f"head pressure {b / 1e6:.2f} MPa out of range"
    if a == PRESSURE_OUT_ROD:
        return f"rod pressure {b / 1e6:.2f} MPa out of range"
    if a == PRESSURE_SETTLING:
        return (f"in range for only {b * 1e3:.1f} ms of fresh samples, less than the check's time filter: "
                "no evidence yet that the condition cleared")
    return f"p_head + p_rod = {b / 1e6:.2f} MPa: supply pressure lost"


def _mismatch(a: float, b: float) -> str:
    if a == MISMATCH_RAMP_NO_MOTION:
        return (f"the breakaway ramp held {b * 1e3:+.2f} mA extra at its limit with not one sensor count of "
                f"motion (frozen position sensor, or a rod stuck beyond the ramp's reach)")
    if a == MISMATCH_FROZEN:
        return (f"not one sensor count of motion while the valve's flow must have moved the rod "
                f"{b * 1e3:+.3f} mm (frozen position sensor or runaway)")
    end = "extended" if a == MISMATCH_END_STOP_EXTENDED else "retracted"
    return (f"the chamber pressures show the rod held against the {end} end stop while the sensor "
            f"reads {b * 1e3:.3f} mm (frozen position sensor or a stall mid-stroke)")


def _nonfinite(a: float, b: float, detail: str) -> str:
    if a == NONFINITE_CURRENT:
        return f"valve current {b!r} A"
    if a == NONFINITE_REFERENCE:
        return f"reference position {b!r} m"
    return f"the control step raised {detail or 'an arithmetic error'}"


def fault_message(code: FaultCode | int, a: float = 0.0, b: float = 0.0, detail: str = "") -> str:
    """The human-readable message for a recorded fault (off the tick: it formats strings)."""
    code = FaultCode(code)
    if code is FaultCode.SENSOR_IMPLAUSIBLE:
        detail = _implausible(a, b)
    elif code is FaultCode.PRESSURE_RANGE:
        detail = _pressure(a, b)
    elif code is FaultCode.POSITION_MOTION_MISMATCH:
        detail = _mismatch(a, b)
    elif code is FaultCode.CONTROL_NONFINITE:
        detail = _nonfinite(a, b, detail)
    template = _MESSAGES.get(code, code.label)
    return template.format(a=a, b=b, a_ms=a * 1e3, b_ms=b * 1e3, a_mm=a * 1e3, b_mm=b * 1e3, a_mA=a * 1e3,
                           detail=detail or "no detail")
