"""Target payloads: size, parsing, validation, duplicate ids and rate. Pure: no Zenoh, no threads.

A target is a UTF-8 JSON object ``{"id": ..., "x_m": ..., "y_m": ...}`` naming any non-empty
subset of the configured axes (``<axis>_m``), optionally ``move_time_s`` and
``max_velocity_m_per_s``. Everything else is rejected with a code and a sentence that says what
is wrong, and never reaches ``RuntimeHandle.submit_target``.

Order of the checks:

1. size (``max_payload_bytes``), from the payload's length before it is copied out of Zenoh;
2. UTF-8, JSON (no NaN/Infinity, no repeated keys, at most ``payload.MAX_DEPTH`` deep), an
   object, a valid ``id`` (``daemon.runtime.payload``: the one decoder of both faces);
3. duplicate id: answered with the earlier answer (marked ``duplicate``), not re-run;
4. fields (no unknown ones, at least one axis), types (a number is an int or float, never a
   bool), finiteness, soft limits less ``soft_limit_margin_m``, move time in
   [``MIN_MOVE_TIME_S``, ``max_move_time_s``], velocity in [``MIN_VELOCITY_M_PER_S``, the axis's
   limit];
5. order: a target that arrived before the newest accepted one is ``superseded`` (see below);
6. rate (token bucket of ``max_rate_hz``, depth ``rate_burst``) over the targets that passed all
   of the above: what the rate protects is the planner, and counting only these means a flood of
   malformed messages cannot lock a good sender out. The cost of a flood is bounded before this
   module, by the ingress budget of the worker that calls it (``workers.DrainWorker``).

The bounds on the rates and times a target may carry are what keep its plan finite: the planner
divides by the velocity and raises the move time to the fifth power, so 5e-324 m/s would plan an
infinite move with NaN coefficients. With the velocity at least ``MIN_VELOCITY_M_PER_S`` and a
distance inside the soft limits, every planned time is finite; the runtime then checks the
planned duration against ``max_move_time_s`` (a slow velocity over a long distance) and refuses
the target with the reason.

Order: every target carries ``arrival_ns``, a stamp taken where it arrived (for a Zenoh put, the
timestamp Zenoh's HLC gave it on receipt, before it waited in a ring; for a query, when it was
taken). A target stamped before the newest accepted target is answered ``superseded`` and never
planned, here and again in the runtime (``Daemon.submit_target``), so targets that queued during
a flood cannot replace one accepted after them.

Ids are compared as strings (``17`` and ``"17"`` are the same target). An id is remembered with
its answer once it has been parsed, whether the target was accepted or rejected, in a bounded
LRU (``duplicate_cache_size``): a corrected target needs a new id. Rejections that happen before
the id is read (size, encoding, JSON) are not remembered, nor are rate rejections (transient: a
retry with the same id after a pause is processed) and runtime errors.

Two LRUs of that size: one for the targets that reached ``submit`` (at most ``max_rate_hz`` of
them a second, so 1024 of them last 20 s at 50 Hz), one for those refused here on their content.
A flood of bad targets, each with a new id, churns only the second: with one LRU 10 000 of them
a second evicted every accepted id within 0.1 s, and a retried copy of an accepted target (a query
repeated after a time-out) was run again, possibly after a newer target, moving the axis back.
"""

from __future__ import annotations

import math
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any

from daemon.runtime.api import TargetRequest, TargetResult
from daemon.runtime.payload import ENCODING, JSON, NON_FINITE, SCHEMA, PayloadError, decode_object, unknown_keys
from daemon.runtime.payload import json_type as _json_type

# Rejection codes (stable, for machines; the reason is for people).
OVERSIZE = "oversize"
RATE = "rate"
TYPE = "type"
LIMITS = "limits"
SUPERSEDED = "superseded"    # arrived before the newest accepted target: never planned
RUNTIME = "runtime"          # the runtime refused it (state, planning)
RUNTIME_ERROR = "runtime_error"  # the runtime raised: not remembered, a retry runs again
CODES = (OVERSIZE, RATE, ENCODING, JSON, NON_FINITE, SCHEMA, TYPE, LIMITS, SUPERSEDED, RUNTIME, RUNTIME_ERROR)

OPTIONAL_FIELDS = ("move_time_s", "max_velocity_m_per_s")

#: Shortest ``move_time_s`` a target may ask for: one 1 kHz tick. The planner never moves faster
#: than the axis's limits allow, so a shorter request means "as fast as allowed", which asking for
#: nothing already does; below it the quintic's T**5 underflows towards 0 (a division by zero).
MIN_MOVE_TIME_S = 1.0e-3
#: Slowest ``max_velocity_m_per_s`` a target may ask for: 1 mm/s. It keeps distance / velocity
#: finite for every distance inside the soft limits (5e-324 m/s planned an infinite, NaN move);
#: slower than this, any move worth making outlasts ``max_move_time_s`` anyway, which the runtime
#: checks on the planned duration.
MIN_VELOCITY_M_PER_S = 1.0e-3


@dataclass(frozen=True, slots=True)
class TargetAnswer:
    """What the sender is told: the reply to a targets query, the data of a put's event."""

    target_id: str | None
    accepted: bool
    code: str = ""               # one of CODES when rejected
    reason: str = ""
    replanned: bool = False
    planned_duration_s: float = 0.0
    duplicate: bool = False      # the earlier answer to this id, not a new run
    submitted: bool = False      # this message reached submit_target

    def to_json(self) -> dict[str, Any]:
        return {"id": self.target_id, "accepted": self.accepted, "code": self.code, "reason": self.reason,
                "replanned": self.replanned, "planned_duration_s": self.planned_duration_s,
                "duplicate": self.duplicate}


_Reject = PayloadError  # one exception type for the decoder's refusals and the validator's


@dataclass(frozen=True, slots=True)
class AxisBounds:
    min_m: float          # soft_min_m + margin
    max_m: float          # soft_max_m - margin
    velocity_m_per_s: float


class TargetValidator:
    """Turns a payload's bytes into a ``TargetRequest`` or raises ``_Reject`` (via ``parse``)."""

    def __init__(self, bounds: Mapping[str, AxisBounds], margin_m: float, max_id_length: int = 64,
                 max_move_time_s: float = 30.0) -> None:
        if not bounds:
            raise ValueError("at least one axis")
        for name, b in bounds.items():
            if not b.min_m < b.max_m:
                raise ValueError(f"axis {name}: soft limits less the margin leave no range "
                                 f"([{b.min_m}, {b.max_m}] m)")
        self.bounds = dict(bounds)
        self.margin_m = margin_m
        self.max_id_length = max_id_length
        self.max_move_time_s = max_move_time_s
        self.axis_fields = {f"{a}_m": a for a in self.bounds}
        self.known_fields = ("id", *self.axis_fields, *OPTIONAL_FIELDS)

    @classmethod
    def from_config(cls, cfg) -> TargetValidator:
        """From a ``DaemonConfig``: soft limits per axis, ``cfg.targets`` for the rest."""
        pol = cfg.targets
        m = pol.soft_limit_margin_m
        bounds = {name: AxisBounds(ax.limits.soft_min_m + m, ax.limits.soft_max_m - m, ax.limits.velocity_m_per_s)
                  for name, ax in cfg.axes.items()}
        return cls(bounds, m, pol.max_id_length, pol.max_move_time_s)

    # -- parsing ------------------------------------------------------------------------------
    def decode(self, data: bytes) -> dict[str, Any]:
        return decode_object(data)

    def target_id(self, obj: Mapping[str, Any]) -> str:
        if "id" not in obj:
            raise _Reject(SCHEMA, "missing field 'id'")
        raw = obj["id"]
        if isinstance(raw, bool) or not isinstance(raw, (str, int)):
            raise _Reject(TYPE, f"id must be a string or an integer, got {_json_type(raw)}")
        tid = raw if isinstance(raw, str) else str(raw)
        if not tid:
            raise _Reject(SCHEMA, "id must not be empty")
        if len(tid) > self.max_id_length:
            raise _Reject(SCHEMA, f"id is {len(tid)} characters long, more than the {self.max_id_length} allowed")
        if not tid.isprintable():
            raise _Reject(SCHEMA, "id must not contain control characters")
        return tid

    def check(self, tid: str, obj: Mapping[str, Any]) -> TargetRequest | str:
        """``request`` for callers that want the reason as a string (the control socket, scripts)."""
        try:
            return self.request(tid, obj)
        except _Reject as rej:
            return rej.reason

    def request(self, tid: str, obj: Mapping[str, Any], arrival_ns: int | None = None) -> TargetRequest:
        unknown = unknown_keys(obj, self.known_fields)
        if unknown:
            raise _Reject(SCHEMA, f"{unknown} (known: {', '.join(self.known_fields)})")
        positions: dict[str, float] = {}
        for fname, axis in self.axis_fields.items():
            if fname not in obj:
                continue
            v = _number(fname, obj[fname])
            b = self.bounds[axis]
            if not b.min_m <= v <= b.max_m:
                raise _Reject(LIMITS, f"{fname} = {v:.6g} m is outside the soft limits less the "
                                      f"{self.margin_m * 1e3:g} mm margin: [{b.min_m:.6g}, {b.max_m:.6g}] m")
            positions[axis] = v
        if not positions:
            raise _Reject(SCHEMA, f"no axis position given (expected at least one of {', '.join(self.axis_fields)})")
        move_time = None
        if obj.get("move_time_s") is not None:
            move_time = _number("move_time_s", obj["move_time_s"])
            if not MIN_MOVE_TIME_S <= move_time <= self.max_move_time_s:
                raise _Reject(LIMITS, f"move_time_s = {move_time:.6g} s must be > 0: at least {MIN_MOVE_TIME_S:g} s "
                                      f"and at most {self.max_move_time_s:g} s")
        vmax = None
        if obj.get("max_velocity_m_per_s") is not None:
            vmax = _number("max_velocity_m_per_s", obj["max_velocity_m_per_s"])
            if not vmax >= MIN_VELOCITY_M_PER_S:
                raise _Reject(LIMITS, f"max_velocity_m_per_s = {vmax:.6g} m/s must be > 0: at least "
                                      f"{MIN_VELOCITY_M_PER_S:g} m/s")
            for axis in positions:
                limit = self.bounds[axis].velocity_m_per_s
                if vmax > limit:
                    raise _Reject(LIMITS, f"max_velocity_m_per_s = {vmax:.6g} m/s exceeds axis {axis}'s configured "
                                          f"limit {limit:g} m/s (it can only lower it)")
        return TargetRequest(target_id=tid, positions_m=positions, move_time_s=move_time, max_velocity_m_per_s=vmax,
                             arrival_ns=arrival_ns)


def _number(name: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise _Reject(TYPE, f"{name} must be a number, got {_json_type(v)}")
    try:
        f = float(v)
    except OverflowError:
        raise _Reject(NON_FINITE, f"{name} is not finite (too large)") from None
    if not math.isfinite(f):
        raise _Reject(NON_FINITE, f"{name} is not finite")
    return f


class TokenBucket:
    """``rate_hz`` tokens per second, at most ``burst`` stored; ``allow()`` takes one if there is one."""

    __slots__ = ("_clock", "_t", "_tokens", "burst", "rate_hz")

    def __init__(self, rate_hz: float, burst: int, clock: Callable[[], float] = time.monotonic) -> None:
        self.rate_hz = float(rate_hz)
        self.burst = float(burst)
        self._clock = clock
        self._tokens = float(burst)
        self._t = clock()

    def allow(self) -> bool:
        now = self._clock()
        tokens = min(self.burst, self._tokens + (now - self._t) * self.rate_hz)
        self._t = now
        if tokens >= 1.0 - 1e-9:  # a sender exactly at the rate must not lose to rounding
            self._tokens = max(0.0, tokens - 1.0)
            return True
        self._tokens = tokens
        return False


class DuplicateCache:
    """Bounded LRU of id -> earlier answer."""

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self._d: OrderedDict[str, TargetAnswer] = OrderedDict()

    def get(self, tid: str) -> TargetAnswer | None:
        a = self._d.get(tid)
        if a is not None:
            self._d.move_to_end(tid)
        return a

    def put(self, tid: str, answer: TargetAnswer) -> None:
        self._d[tid] = answer
        self._d.move_to_end(tid)
        while len(self._d) > self.capacity:
            self._d.popitem(last=False)

    def __len__(self) -> int:
        return len(self._d)


@dataclass(slots=True)
class IntakeCounters:
    received: int = 0
    submitted: int = 0
    accepted: int = 0
    duplicates: int = 0
    rejected: dict[str, int] = field(default_factory=lambda: dict.fromkeys(CODES, 0))

    def as_dict(self) -> dict[str, Any]:
        return {"received": self.received, "submitted": self.submitted, "accepted": self.accepted,
                "duplicates": self.duplicates, "rejected": dict(self.rejected)}


class TargetIntake:
    """Size, rate, parse, duplicates, validation, then ``submit``. Thread-safe (one lock).

    The lock is held across ``submit`` so that two copies of one id arriving at once (a put and a
    query) run once. Only network threads take it; the tick never does.
    """

    def __init__(self, validator: TargetValidator, max_payload_bytes: int, max_rate_hz: float, rate_burst: int,
                 duplicate_cache_size: int, clock: Callable[[], float] = time.monotonic) -> None:
        self.validator = validator
        self.max_payload_bytes = max_payload_bytes
        self.max_rate_hz = max_rate_hz
        self.bucket = TokenBucket(max_rate_hz, rate_burst, clock)
        self.cache = DuplicateCache(duplicate_cache_size)           # submitted: accepted or refused by the runtime
        self.refused_cache = DuplicateCache(duplicate_cache_size)   # refused here on their content (module docstring)
        self.counters = IntakeCounters()
        self._lock = threading.Lock()
        self.newest_accepted_ns = -1  # arrival stamp of the newest target accepted through here

    @classmethod
    def from_config(cls, cfg, clock: Callable[[], float] = time.monotonic) -> TargetIntake:
        p = cfg.targets
        return cls(TargetValidator.from_config(cfg), p.max_payload_bytes, p.max_rate_hz, p.rate_burst,
                   p.duplicate_cache_size, clock)

    def handle_bytes(self, data: bytes, submit: Callable[[TargetRequest], TargetResult],
                     arrival_ns: int | None = None) -> TargetAnswer:
        return self.handle(len(data), lambda: data, submit, arrival_ns)

    def handle(self, size: int, read: Callable[[], bytes],
               submit: Callable[[TargetRequest], TargetResult], arrival_ns: int | None = None) -> TargetAnswer:
        """``size`` is checked before ``read()`` copies the payload out of Zenoh. ``arrival_ns``: where
        the message arrived (module docstring, "Order"); None lets the runtime stamp it."""
        with self._lock:
            c = self.counters
            c.received += 1
            if size > self.max_payload_bytes:
                return self._rejected(None, OVERSIZE, f"payload is {size} bytes, more than the "
                                                      f"{self.max_payload_bytes} allowed")
            tid = None
            try:
                obj = self.validator.decode(read())
                tid = self.validator.target_id(obj)
                earlier = self.cache.get(tid) or self.refused_cache.get(tid)
                if earlier is not None:
                    c.duplicates += 1
                    return replace(earlier, duplicate=True, submitted=False)
                req = self.validator.request(tid, obj, arrival_ns)
                if arrival_ns is not None and arrival_ns < self.newest_accepted_ns:
                    # Queued (in a ring, behind a flood) while a newer target was accepted: it must
                    # not replace that one. Before the rate, so stale messages spend no tokens.
                    raise _Reject(SUPERSEDED, superseded_reason(arrival_ns, self.newest_accepted_ns))
            except _Reject as rej:
                answer = self._rejected(tid, rej.code, rej.reason)
                if tid is not None:
                    self.refused_cache.put(tid, answer)
                return answer
            if not self.bucket.allow():
                return self._rejected(tid, RATE, f"targets arrive faster than the {self.max_rate_hz:g} Hz allowed "
                                                 "(rate limit); send it again later")
            c.submitted += 1
            try:
                result = submit(req)
            except Exception as exc:  # noqa: BLE001 - the runtime's bug or shutdown: say so, do not remember it
                return self._rejected(tid, RUNTIME_ERROR, f"the runtime failed to take the target: {exc!r}",
                                      submitted=True)
            if result.accepted:
                c.accepted += 1
                if arrival_ns is not None and arrival_ns > self.newest_accepted_ns:
                    self.newest_accepted_ns = arrival_ns
                answer = TargetAnswer(tid, True, replanned=result.replanned,
                                      planned_duration_s=result.planned_duration_s, submitted=True)
            else:
                answer = self._rejected(tid, SUPERSEDED if result.superseded else RUNTIME,
                                        result.reason or "rejected by the runtime", submitted=True)
            self.cache.put(tid, answer)
            return answer

    def refuse(self, code: str, reason: str) -> TargetAnswer:
        """A target message refused before its payload is looked at (wrong key, no payload): counted."""
        with self._lock:
            self.counters.received += 1
            return self._rejected(None, code, reason)

    def _rejected(self, tid: str | None, code: str, reason: str, submitted: bool = False) -> TargetAnswer:
        self.counters.rejected[code] += 1
        return TargetAnswer(tid, False, code=code, reason=reason, submitted=submitted)


def superseded_reason(arrival_ns: int, newest_ns: int) -> str:
    return (f"superseded: a target that arrived {(newest_ns - arrival_ns) * 1e-6:.3f} ms after this one "
            "was accepted first (targets are taken in the order they arrived)")
