"""The telemetry row's pin table: every field of the row named once, with its offset.

As LinuxCNC's HAL names every pin once, the tick writes the row of ``daemon.runtime.telemetry`` by
these names and every reader (the Zenoh codec, recorders, the live view, experiments in real time)
finds a column by them (``axis_column``), never by a hand-counted index. It lives on the base floor,
below the config, so the config can size the ring (``row_width``) from the same table the tick
writes: pure data, no imports.

Row layout (``columns``): ``tick`` (the clock's deadline index k), ``t_s`` (tick time, seconds since
the loop started), then per axis, in config order, the ``AXIS_FIELDS`` below, prefixed with the
axis name (``x.position_m``). ``state`` is the ``AxisState`` value as a float.
"""

from __future__ import annotations

from collections.abc import Sequence

AXIS_FIELDS = (
    "desired_position_m",
    "position_m",
    "desired_velocity_m_per_s",
    "velocity_m_per_s",          # observer estimate (eq. 13-15)
    "accel_m_per_s2",            # observer estimate (eq. 16-18)
    "friction_N",                # friction estimate (eq. 8)
    "force_N",                   # applied force from the pressures, eq. 1
    "p_head_Pa",
    "p_rod_Pa",
    "current_A",                 # commanded valve current
    "state",                     # AxisState value
    # Appended after ``state`` (a telemetry decoder ignores the columns past the ones it knows): the
    # rest of the observer (eqs. 8, 15-16) and the reference's acceleration, what the sinusoid
    # experiments analyse, so they run from the row in real time as in lockstep.
    "desired_accel_m_per_s2",
    "coulomb_param_N",           # a_hat, the Coulomb parameter estimate (eq. 8)
    "static_weight",             # lambda of eq. 15 (1 at rest, 0 above the threshold velocity)
    "net_friction_N",            # F_net_hat, eq. 16
    "observer_dt_s",             # sample interval the observer integrated this tick (0: stale sample, no
                                 # update; while the axis is not controlled, its last update's)
)
HEAD_FIELDS = ("tick", "t_s")

#: The pin table: field name -> offset (in the row's head, or in an axis's block of the row).
HEAD_PIN: dict[str, int] = {f: i for i, f in enumerate(HEAD_FIELDS)}
AXIS_PIN: dict[str, int] = {f: i for i, f in enumerate(AXIS_FIELDS)}


def axis_column(axis_index: int, field: str) -> int:
    """Column of ``field`` of the axis at ``axis_index`` (config order) in a ring row."""
    return len(HEAD_FIELDS) + axis_index * len(AXIS_FIELDS) + AXIS_PIN[field]


def columns(axes: Sequence[str]) -> tuple[str, ...]:
    return HEAD_FIELDS + tuple(f"{a}.{f}" for a in axes for f in AXIS_FIELDS)


def row_width(n_axes: int) -> int:
    """Float64 values in one ring row for ``n_axes`` axes."""
    return len(HEAD_FIELDS) + n_axes * len(AXIS_FIELDS)
