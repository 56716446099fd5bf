"""The limit-cycle figure of the certificate: the hold's peak-to-peak with the valve's lap and play removed.

The lap and the torque-motor play are a deadband in the loop; a gain set that is linearly unstable
can look settled behind them (the oscillation dies inside the deadband) and then limit-cycles on
the next machine, or after wear. With both removed, what is left to bound an unstable loop is the
valve's saturation and the orifices' square root: an unstable gain set grows to millimetres. The run:
rest at the start, a small quintic step (it excites the loop the way a target does), then a hold;
the peak-to-peak of the measured position and of the current over the end of the hold are the
figures (``hydrotrack tune``, ``tune-pd``/``tune-afc``).

This module holds the figure and how it is judged; the run is the daemon's own tick on a lockstep
plant (``daemon.experiments.limit_cycle.hold_ripple``), a floor above the control code.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

#: The plant overrides that remove the valve's lap and the torque motor's play.
NO_DEADBAND = ("valve.lap_fraction=0", "valve.hysteresis_fraction=0")


@dataclass(frozen=True, slots=True)
class HoldRipple:
    position_pp_m: float
    current_pp_A: float
    position_pp_counts: float
    settled: bool  # position p-p within ``max_counts`` sensor counts
    #: Why the run gave no figure ("" when it did): the loop refused the step or latched a fault
    #: (the figures are then inf, and it does not settle).
    fault: str = ""


def faulted(reason: str) -> HoldRipple:
    """A hold the loop's supervision stopped: no figure, and not settled."""
    inf = float("inf")
    return HoldRipple(inf, inf, inf, False, reason)


def ripple_of(positions_m: Sequence[float], currents_A: Sequence[float], resolution_m: float,
              max_counts: float = 2.0) -> HoldRipple:
    """The hold's figures from the positions measured and the currents applied over its window."""
    pp = max(positions_m) - min(positions_m)
    return HoldRipple(pp, max(currents_A) - min(currents_A), pp / resolution_m, pp / resolution_m <= max_counts + 1e-9)
