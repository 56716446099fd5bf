"""Fault-injection state of the emulator process: what is broken on each axis and on the link.

Set at run time through the control channel (``hal.wire`` CONTROL ``fault`` / ``clear``). The server
consults it every tick; with no fault active the per-tick cost is one attribute test per axis.
Randomness (spikes, loss) comes from a seeded ``random.Random`` so a lockstep run with faults is
reproducible.
"""

from __future__ import annotations

import random
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

AXIS_KINDS = ("dropout", "stuck", "spikes", "open_circuit", "supply_loss", "valve_stuck")
LINK_KINDS = ("delay", "loss")
KINDS = AXIS_KINDS + LINK_KINDS

DEFAULT_SUPPLY_LOSS_PA = 0.3e6


class FaultError(ValueError):
    """A fault request names an unknown kind or axis, or has bad arguments."""


@dataclass(slots=True)
class AxisFaults:
    dropout: bool = False
    stuck: bool = False
    stuck_counts: int | None = None  # None: freeze at the next sample's value
    spikes_counts: int = 0
    spikes_probability: float = 0.0
    p_head_open: bool = False
    p_rod_open: bool = False
    supply_lost: bool = False
    supply_pressure_Pa: float = DEFAULT_SUPPLY_LOSS_PA
    valve_stuck: bool = False
    valve_stuck_current_A: float | None = None  # None: freeze at the present current
    active: bool = False  # any of the above

    def refresh(self) -> None:
        self.active = (self.dropout or self.stuck or self.spikes_counts != 0 or self.p_head_open
                       or self.p_rod_open or self.supply_lost or self.valve_stuck)

    def describe(self) -> dict[str, Any]:
        d: dict[str, Any] = {}
        if self.dropout:
            d["dropout"] = {}
        if self.stuck:
            d["stuck"] = {"value_counts": self.stuck_counts}
        if self.spikes_counts:
            d["spikes"] = {"amplitude_counts": self.spikes_counts, "probability": self.spikes_probability}
        if self.p_head_open or self.p_rod_open:
            which = "both" if self.p_head_open and self.p_rod_open else ("head" if self.p_head_open else "rod")
            d["open_circuit"] = {"which": which}
        if self.supply_lost:
            d["supply_loss"] = {"pressure_Pa": self.supply_pressure_Pa}
        if self.valve_stuck:
            d["valve_stuck"] = {"current_A": self.valve_stuck_current_A}
        return d


@dataclass(slots=True)
class LinkFaults:
    delay_ns: int = 0
    loss_fraction: float = 0.0
    active: bool = False

    def refresh(self) -> None:
        self.active = self.delay_ns > 0 or self.loss_fraction > 0.0


class FaultState:
    """Per-axis and link faults, changed by ``inject``/``clear`` (control channel, off the tick)."""

    def __init__(self, axes: Sequence[str], seed: int = 0) -> None:
        self.axes = tuple(axes)
        self.axis = tuple(AxisFaults() for _ in self.axes)
        self.link = LinkFaults()
        self.rng = random.Random(seed ^ 0x5EED_FA17)
        #: Bumped on every change; the server re-applies plant-side faults (supply) when it moves.
        self.generation = 0

    def _targets(self, axis: str | None) -> list[int]:
        if axis is None or axis == "" or axis == "all":
            return list(range(len(self.axes)))
        try:
            return [self.axes.index(axis)]
        except ValueError:
            raise FaultError(f"unknown axis {axis!r}; axes: {', '.join(self.axes)}") from None

    def inject(self, kind: str, axis: str | None = None, args: Mapping[str, Any] | None = None) -> None:
        kind = kind.replace("-", "_")
        a = dict(args or {})
        if kind not in KINDS:
            raise FaultError(f"unknown fault kind {kind!r}; kinds: {', '.join(KINDS)}")
        try:
            if kind == "delay":
                ms = float(a.get("ms", 0.0))
                if not 0.0 <= ms <= 10_000.0:
                    raise FaultError(f"delay ms {ms} outside 0..10000")
                self.link.delay_ns = int(ms * 1e6)
            elif kind == "loss":
                frac = float(a.get("fraction", 0.0))
                if not 0.0 <= frac <= 1.0:
                    raise FaultError(f"loss fraction {frac} outside 0..1")
                self.link.loss_fraction = frac
            else:
                for k in self._targets(axis):
                    self._inject_axis(self.axis[k], kind, a)
        except (TypeError, ValueError) as err:
            if isinstance(err, FaultError):
                raise
            raise FaultError(f"fault {kind}: bad argument: {err}") from None
        self.link.refresh()
        self.generation += 1

    @staticmethod
    def _inject_axis(f: AxisFaults, kind: str, a: dict[str, Any]) -> None:
        if kind == "dropout":
            f.dropout = True
        elif kind == "stuck":
            f.stuck = True
            v = a.get("value_counts")
            f.stuck_counts = None if v is None else int(v)
        elif kind == "spikes":
            n = int(a.get("amplitude_counts", 400))
            p = float(a.get("probability", 0.05))
            if n <= 0 or not 0.0 < p <= 1.0:
                raise FaultError(f"spikes need amplitude_counts > 0 and 0 < probability <= 1, got {n}, {p}")
            f.spikes_counts, f.spikes_probability = n, p
        elif kind == "open_circuit":
            which = str(a.get("which", "both"))
            if which not in ("head", "rod", "both"):
                raise FaultError(f"open_circuit which must be head, rod or both, got {which!r}")
            f.p_head_open = f.p_head_open or which in ("head", "both")
            f.p_rod_open = f.p_rod_open or which in ("rod", "both")
        elif kind == "supply_loss":
            p = float(a.get("pressure_Pa", DEFAULT_SUPPLY_LOSS_PA))
            if p < 0.0:
                raise FaultError(f"supply_loss pressure_Pa must be >= 0, got {p}")
            f.supply_lost, f.supply_pressure_Pa = True, p
        elif kind == "valve_stuck":
            f.valve_stuck = True
            v = a.get("current_A")
            f.valve_stuck_current_A = None if v is None else float(v)
        f.refresh()

    def clear(self, axis: str | None = None, kind: str | None = None) -> None:
        if kind is not None:
            kind = kind.replace("-", "_")
            if kind not in KINDS:
                raise FaultError(f"unknown fault kind {kind!r}; kinds: {', '.join(KINDS)}")
        if kind is None or kind in LINK_KINDS:
            if kind in (None, "delay"):
                self.link.delay_ns = 0
            if kind in (None, "loss"):
                self.link.loss_fraction = 0.0
            self.link.refresh()
        if kind is None or kind in AXIS_KINDS:
            for k in self._targets(axis):
                f = self.axis[k]
                if kind is None:
                    self.axis[k].__init__()  # type: ignore[misc]
                    continue
                if kind == "dropout":
                    f.dropout = False
                elif kind == "stuck":
                    f.stuck, f.stuck_counts = False, None
                elif kind == "spikes":
                    f.spikes_counts, f.spikes_probability = 0, 0.0
                elif kind == "open_circuit":
                    f.p_head_open = f.p_rod_open = False
                elif kind == "supply_loss":
                    f.supply_lost = False
                elif kind == "valve_stuck":
                    f.valve_stuck, f.valve_stuck_current_A = False, None
                f.refresh()
        self.generation += 1

    def describe(self) -> dict[str, Any]:
        return {
            "axes": {ax: f.describe() for ax, f in zip(self.axes, self.axis, strict=True)},
            "link": {"delay_ms": self.link.delay_ns / 1e6, "loss_fraction": self.link.loss_fraction},
        }
