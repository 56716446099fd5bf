"""One channel naming for every recording and the live view.

Every recorder (``hydrotrack run --record``, ``hydrotrack record``, each experiment) and the live
view (``hydrotrack viz``: Foxglove and the operator page) name the signals from this table, so one
Foxglove layout (``config/foxglove-layout.json``) and one PlotJuggler set-up serve all of them.

=====================  ============  ==================================================================
topic                  rate          message (JSON, schema below)
=====================  ============  ==================================================================
``/axis/<axis>``       every tick    ``AxisSample``: tick, t_s, the ring's ``AXIS_FIELDS``, error_m,
                                     state_name (experiments add their extra fields, e.g. true_*)
``/events``            as they come  ``Event``: the daemon's event JSON (``daemon.net.messages``)
``/status``            ~10 Hz        ``Status``: the daemon's status JSON
``/faults``            on change     ``Faults``: the active faults with their messages
=====================  ============  ==================================================================

PlotJuggler flattens a JSON message into ``/axis/x/position_m``-style series; Foxglove plots
``/axis/x.position_m``. A CSV column is ``<axis>.<field>`` (``x.position_m``), after ``tick`` and
``t_s``: the same field names. Units are in the names (SI); ``state`` is the ``AxisState`` value.

Message time (MCAP log_time, Foxglove's timeline) is the row's loop time placed in UTC by the loop's
anchor (``daemon.timing.anchor``): a recording lines up with the journal and the vision computer's log.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence

import numpy as np

from daemon.runtime.telemetry import AXIS_FIELDS, AXIS_PIN

try:
    from daemon.runtime.states import STATE_NAMES
except ImportError:  # pragma: no cover
    STATE_NAMES = ()

EVENTS_TOPIC = "/events"
STATUS_TOPIC = "/status"
FAULTS_TOPIC = "/faults"

#: field -> (unit, description). The ring's fields first (in ``AXIS_FIELDS`` order), then derived ones.
AXIS_SAMPLE_FIELDS: dict[str, tuple[str, str]] = {
    "desired_position_m": ("m", "reference position (quintic trajectory)"),
    "position_m": ("m", "measured position"),
    "desired_velocity_m_per_s": ("m/s", "reference velocity"),
    "velocity_m_per_s": ("m/s", "observer velocity estimate (eq. 13-15)"),
    "accel_m_per_s2": ("m/s^2", "observer acceleration estimate (eq. 16-18)"),
    "friction_N": ("N", "friction estimate (eq. 8)"),
    "force_N": ("N", "applied force from the pressures (eq. 1)"),
    "p_head_Pa": ("Pa", "head-side pressure"),
    "p_rod_Pa": ("Pa", "rod-side pressure"),
    "current_A": ("A", "commanded valve current"),
    "state": ("1", "AxisState value"),
    "desired_accel_m_per_s2": ("m/s^2", "reference acceleration"),
    "coulomb_param_N": ("N", "Coulomb friction parameter estimate (eq. 8)"),
    "static_weight": ("1", "static-friction weight lambda (eq. 15)"),
    "net_friction_N": ("N", "net friction estimate (eq. 16)"),
    "observer_dt_s": ("s", "sample interval the observer integrated this tick (0: stale sample)"),
}
assert tuple(AXIS_SAMPLE_FIELDS) == AXIS_FIELDS, "the naming table must follow the telemetry ring"
DERIVED_FIELDS = {"error_m": ("m", "following error, desired_position_m - position_m")}
#: Fields only an experiment (simulated plant, ground truth) records; optional in the schema.
EXPERIMENT_FIELDS: dict[str, tuple[str, str]] = {
    "true_position_m": ("m", "plant ground truth (NaN on hardware)"),
    "true_velocity_m_per_s": ("m/s", "plant ground truth"),
    "true_accel_m_per_s2": ("m/s^2", "plant ground truth"),
    "true_friction_N": ("N", "plant ground truth"),
    "true_spool": ("1", "plant ground truth: spool position, fraction of full stroke"),
}


#: An experiment's short column names (``daemon.experiments.record``, ``signals``) -> channel field.
#: Columns not in here keep their own name with the unit appended (``static_weight``, ``v_offline_m_per_s``).
SHORT_NAMES: dict[str, str] = {
    "x_d": "desired_position_m", "v_d": "desired_velocity_m_per_s", "a_d": "desired_accel_m_per_s2",
    "x": "position_m", "v_hat": "velocity_m_per_s", "acc_hat": "accel_m_per_s2",
    "f_applied": "force_N", "f_coulomb_hat": "friction_N", "f_net_hat": "net_friction_N",
    "coulomb_param_hat": "coulomb_param_N", "p_head": "p_head_Pa", "p_rod": "p_rod_Pa", "current": "current_A",
    "true_x": "true_position_m", "true_v": "true_velocity_m_per_s", "true_a": "true_accel_m_per_s2",
    "true_friction": "true_friction_N", "true_spool": "true_spool",
}


def unit_suffix(name: str, unit: str) -> str:
    """``name`` with its unit as the project spells units in names (m/s -> m_per_s, m/s^2 -> m_per_s2)."""
    u = unit.replace("/", "_per_").replace("^2", "2")
    return f"{name}_{u}" if u and u != "1" else name


def field_of(short: str, unit: str) -> str:
    return SHORT_NAMES.get(short) or unit_suffix(short, unit)


def axis_topic(axis: str) -> str:
    return f"/axis/{axis}"


def csv_column(axis: str, field: str) -> str:
    return f"{axis}.{field}"


def _number(desc: str, unit: str) -> dict:
    # null: JSON has no NaN (a sensor with no value, ground truth on hardware)
    return {"type": ["number", "null"], "description": f"{desc} [{unit}]"}


AXIS_SAMPLE_SCHEMA: dict = {
    "title": "hydrotrack.AxisSample",
    "description": "One control tick of one axis (SI units, names carry them)",
    "type": "object",
    "properties": {
        "tick": {"type": "integer", "description": "loop deadline index k (jumps where the loop skipped deadlines)"},
        "row": {"type": "integer", "description": "sample number: rows the loop wrote since it started; "
                                                  "consecutive, so a gap is a lost sample"},
        "t_s": {"type": "number", "description": "loop time, s since the loop started"},
        **{f: _number(d, u) for f, (u, d) in AXIS_SAMPLE_FIELDS.items() if f != "state"},
        "state": {"type": "integer", "description": "AxisState value"},
        "state_name": {"type": "string", "description": "AxisState name"},
        **{f: _number(d, u) for f, (u, d) in DERIVED_FIELDS.items()},
        **{f: _number(d, u) for f, (u, d) in EXPERIMENT_FIELDS.items()},
    },
    # The daemon's messages (live, run --record, record) carry every property but the experiment
    # ones; an experiment's carry what it recorded (a quasistatic run has no reference, so no
    # desired_position_m): only tick and t_s are always there.
    "required": ["tick", "row", "t_s"],
}

EVENT_SCHEMA: dict = {
    "title": "hydrotrack.Event",
    "type": "object",
    "properties": {
        "seq": {"type": "integer"}, "kind": {"type": "string"}, "t_s": {"type": "number"},
        "t_utc_ns": {"type": ["integer", "null"]}, "loop_start_utc_ns": {"type": ["integer", "null"]},
        "target_id": {"type": ["string", "null"]}, "axis": {"type": ["string", "null"]},
        "source": {"type": "string"}, "data": {"type": "object"},
    },
    "required": ["kind", "t_s"],
}

STATUS_SCHEMA: dict = {
    "title": "hydrotrack.Status",
    "type": "object",
    "properties": {
        "machine": {"type": "string"}, "state": {"type": "string"}, "t_s": {"type": "number"},
        "axes": {"type": "object"}, "faults": {"type": "array"}, "loop": {"type": "object"},
        "time": {"type": ["object", "null"]},
    },
}

FAULTS_SCHEMA: dict = {
    "title": "hydrotrack.Faults",
    "type": "object",
    "properties": {
        "t_s": {"type": "number"},
        "faults": {"type": "array", "items": {"type": "object", "properties": {
            "axis": {"type": ["string", "null"]}, "code": {"type": ["string", "null"]},
            "message": {"type": ["string", "null"]}, "t_s": {"type": ["number", "null"]}}}},
    },
    "required": ["faults"],
}

SCHEMAS = {"axis": AXIS_SAMPLE_SCHEMA, EVENTS_TOPIC: EVENT_SCHEMA, STATUS_TOPIC: STATUS_SCHEMA,
           FAULTS_TOPIC: FAULTS_SCHEMA}


def state_name(value: float) -> str:
    i = int(value)
    return STATE_NAMES[i] if 0 <= i < len(STATE_NAMES) and i == value else str(value)


class AxisMessages:
    """Rows of one axis -> ``AxisSample`` JSON bytes, fast: one %-format per row (json.dumps per
    row costs ~4x as much at 1 kHz x axes), with json.dumps only for a row holding a NaN/inf."""

    def __init__(self) -> None:
        # the ring's fields but state, which goes last with its name; each taken by its pin
        self.fields = tuple(f for f in AXIS_FIELDS if f != "state")
        assert self.fields[:2] == ("desired_position_m", "position_m")  # error_m = the first minus the second
        self._value_ix = [AXIS_PIN[f] for f in self.fields]
        self._state_ix = AXIS_PIN["state"]
        body = ",".join(f'"{f}":%.9g' for f in self.fields)
        self._fmt = '{"tick":%d,"row":%d,"t_s":%.9f,' + body + ',"error_m":%.9g,"state":%d,"state_name":"%s"}'

    def encode(self, tick: int, row: int, t_s: float, values: Sequence[float], state: float) -> bytes:
        """``values`` in ``self.fields`` order (desired_position_m first, position_m second)."""
        err = values[0] - values[1]
        try:
            if math.isfinite(err) and all(math.isfinite(v) for v in values):
                return (self._fmt % (tick, row, t_s, *values, err, state, state_name(state))).encode()
        except (TypeError, ValueError):
            pass
        d: dict[str, float | str | None] = {"tick": int(tick), "row": int(row), "t_s": float(t_s)}
        # not strict: a row whose length does not match (the fast path's TypeError) keeps what it has
        for f, v in zip(self.fields, values, strict=False):
            d[f] = float(v) if math.isfinite(v) else None
        d["error_m"] = float(err) if math.isfinite(err) else None
        d["state"], d["state_name"] = int(state), state_name(state)
        return json.dumps(d, separators=(",", ":")).encode()

    def encode_block(self, ticks: np.ndarray, t_s: np.ndarray, values: np.ndarray, first_row: int) -> list[bytes]:
        """``values`` [n, len(AXIS_FIELDS)] in ring order (``AXIS_PIN``), rows ``first_row``.. -> one
        message per row."""
        out = []
        vals = values[:, self._value_ix].tolist()
        states = values[:, self._state_ix].tolist()
        for i, (k, t, row, st) in enumerate(zip(ticks.tolist(), t_s.tolist(), vals, states, strict=True)):
            out.append(self.encode(int(k), first_row + i, t, row, st))
        return out


def faults_message(t_s: float, faults: list[dict]) -> dict:
    return {"t_s": t_s, "faults": [{"axis": f.get("axis"), "code": f.get("code"), "message": f.get("message"),
                                     "t_s": f.get("t_s")} for f in faults]}


class FaultsOnChange:
    """``/faults`` from a stream of statuses: a message for the first status and whenever the list
    changes, not one per status (the list an operator acts on, not 10 Hz of the same)."""

    def __init__(self) -> None:
        self._key: str | None = None

    def message(self, t_s: float, faults: list[dict]) -> dict | None:
        """The ``/faults`` message when ``faults`` differs from the last list seen, else None."""
        key = json.dumps(faults, sort_keys=True, default=str)
        if key == self._key:
            return None
        self._key = key
        return faults_message(t_s, faults)
