"""What the network face (Zenoh, the local control socket) may ask of the running daemon.

Every method is thread-safe, callable from any non-real-time thread, and returns quickly: nothing
here runs on the tick. Targets are planned on the caller's thread and handed to the tick through
a non-blocking mailbox; events and telemetry come back through buffers the tick fills.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

from daemon.runtime.telemetry import TelemetryRing


@dataclass(frozen=True, slots=True)
class TargetRequest:
    """A syntactically valid target: the network layer has checked types, finiteness, known axes,
    soft limits less the margin, size and rate. The runtime checks state and plans."""

    target_id: str
    positions_m: Mapping[str, float]            # any non-empty subset of the configured axes
    move_time_s: float | None = None            # ask for a longer move than the limits need
    max_velocity_m_per_s: float | None = None   # lower the planning velocity limit for this move
    # Where it arrived, ns on the wall clock (a Zenoh put: its HLC timestamp on receipt); None:
    # the runtime stamps it when called. One older than the newest accepted target is superseded.
    arrival_ns: int | None = None


@dataclass(frozen=True, slots=True)
class TargetResult:
    accepted: bool
    reason: str = ""                            # why rejected; empty when accepted
    replanned: bool = False                     # accepted during a running move, replanned from it
    planned_duration_s: float = 0.0             # longest axis's move time
    superseded: bool = False                    # rejected: it arrived before the newest accepted target


@dataclass(slots=True)
class Event:
    """One event for the network: kind in EVENT_KINDS, ``data`` JSON-serialisable."""

    kind: str
    t_s: float
    target_id: str | None = None
    axis: str | None = None
    data: dict[str, Any] = field(default_factory=dict)


#: accepted, rejected (reason), replanned, in_position (final_error_m, settle_time_s per axis),
#: aborted (a newer target, disable, fault or stop took over), fault (code, message), reset.
EVENT_KINDS = ("accepted", "rejected", "replanned", "in_position", "aborted", "fault", "reset", "state")


class RuntimeHandle(Protocol):
    machine: str
    axes: tuple[str, ...]
    telemetry: TelemetryRing

    def submit_target(self, request: TargetRequest) -> TargetResult: ...

    def command(self, name: str, args: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """``enable``/``disable``/``reset`` (optional ``axis``), ``controller`` (``kind``: pd|afc),
        ``gains``, ``config``, ``status``. Returns ``{"ok": bool, ...}`` (``error`` when not ok); for
        enable/disable/reset/controller also ``axes``, what it did to each axis it named: a refused
        command changed none of them."""
        ...

    def status(self) -> dict[str, Any]:
        """Machine and axis states, active faults, loop timing summary (JSON-serialisable)."""
        ...

    def add_event_listener(self, callback: Callable[[Event], None]) -> None:
        """``callback`` is called on a non-real-time thread for every event, in order."""
        ...

    def remove_event_listener(self, callback: Callable[[Event], None]) -> None: ...
