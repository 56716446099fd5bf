"""The telemetry row is written by field name through one pin table (``daemon/runtime/telemetry.py``).

Every field of ``AXIS_FIELDS`` is written by the tick, at the offset the table gives it, with the
value its name says; readers find a column by the same table (``axis_column``).
"""

from __future__ import annotations

import math

import pytest

from bench._loop import enabled_plant_loop
from daemon.config import load_config
from daemon.runtime.telemetry import AXIS_FIELDS, AXIS_PIN, HEAD_FIELDS, HEAD_PIN, axis_column, columns

pytestmark = pytest.mark.timeout(60)

# What each field of an axis block must hold after a tick, read from the loop's own objects.
SOURCE = {
    "desired_position_m": lambda s: s.ctrl.trajectory.position_m,
    "position_m": lambda s: s.ctrl.position_m,
    "desired_velocity_m_per_s": lambda s: s.ctrl.trajectory.velocity_m_per_s,
    "velocity_m_per_s": lambda s: s.ctrl.observer.velocity_m_per_s,
    "accel_m_per_s2": lambda s: s.ctrl.observer.accel_m_per_s2,
    "friction_N": lambda s: s.ctrl.observer.coulomb_friction_N,
    "force_N": lambda s: s.ctrl.force_N,
    "p_head_Pa": lambda s: s.p_head_Pa,
    "p_rod_Pa": lambda s: s.p_rod_Pa,
    "current_A": lambda s: s.command.current_A if s.command.enable else 0.0,
    "desired_accel_m_per_s2": lambda s: s.ctrl.trajectory.accel_m_per_s2,
    "coulomb_param_N": lambda s: s.ctrl.observer.coulomb_param_N,
    "static_weight": lambda s: s.ctrl.observer.static_weight,
    "net_friction_N": lambda s: s.ctrl.observer.net_friction_N,
    "observer_dt_s": lambda s: s.ctrl.observer.dt_used_s,  # a fresh sample every lockstep tick
    "state": lambda s: float(s.state),
}


def test_the_pin_table_names_every_column_once():
    assert set(SOURCE) == set(AXIS_FIELDS)
    cols = columns(("x", "y"))
    assert [cols[HEAD_PIN[f]] for f in HEAD_FIELDS] == list(HEAD_FIELDS)
    for i, axis in enumerate(("x", "y")):
        for f in AXIS_FIELDS:
            assert cols[axis_column(i, f)] == f"{axis}.{f}"
    assert sorted(AXIS_PIN.values()) == list(range(len(AXIS_FIELDS)))


def test_the_tick_writes_every_field_by_name_on_a_moving_axis():
    cfg = load_config(None)
    with enabled_plant_loop(cfg) as (loop, clock):
        for slot, x in zip(loop.slots, (0.2, 0.1), strict=True):
            slot.ctrl.follow(slot.ctrl.plan(x, loop.t_s + cfg.sample_period_s))
        for _ in range(150):  # well into the move: every field away from its initial value
            loop.tick(clock.wait_next())
        ring = loop.telemetry
        buf = ring.buffer
        o = ring.row_offset()
        for k in range(ring.row_len):  # a field nobody writes stays NaN
            buf[o + k] = math.nan
        t = clock.wait_next()
        loop.tick(t)
        rows, _, lost = ring.read(ring.written - 1)
        row = rows[-1]
        assert lost == 0 and not any(math.isnan(v) for v in row)
        assert row[HEAD_PIN["tick"]] == clock.tick_index and row[HEAD_PIN["t_s"]] == pytest.approx(t)
        for i, slot in enumerate(loop.slots):
            for f in AXIS_FIELDS:
                assert row[axis_column(i, f)] == pytest.approx(SOURCE[f](slot), rel=1e-12, abs=0.0), f
            # the fields differ from each other on a moving axis, so a swapped offset shows
            assert row[axis_column(i, "velocity_m_per_s")] != 0.0
            assert row[axis_column(i, "p_head_Pa")] != row[axis_column(i, "p_rod_Pa")]


def test_the_config_sizes_the_ring_from_the_table_the_tick_writes():
    """The config's locked-memory check counts the ring's real row (a hand-counted 11 fields per axis
    once let a ring 40 % larger than the limit through)."""
    from daemon.config import ConfigError
    from daemon.runtime.telemetry import TelemetryRing

    cfg = load_config(None)
    ring = TelemetryRing(tuple(cfg.axes), 64)
    row_bytes = ring.buffer.itemsize * len(ring.buffer) // ring.capacity
    most = (64 << 20) // row_bytes
    assert load_config(None, [f"loop.telemetry_rows={most}"]).loop.telemetry_rows == most
    with pytest.raises(ConfigError, match=rf"loop.telemetry_rows.*{most + 1} rows of {row_bytes} bytes"):
        load_config(None, [f"loop.telemetry_rows={most + 1}"])
