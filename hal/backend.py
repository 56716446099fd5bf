"""The backend interface every way of reaching the machine implements.

Modelled on python-can's ``BusABC``: a small surface, many implementations, picked by name.
Lifecycle: ``open()`` once, then per tick ``read()`` and ``write()``, ``safe()`` whenever the daemon
wants the valves at their safe output, ``close()`` once (it calls ``safe()`` first).

Optional capabilities are declared here with harmless defaults, as ``BusABC`` declares
``flush_tx_buffer`` or ``state``: a caller asks the backend, it never probes attributes or switches
on names. Each default says "not supported" in the plainest way:

- ``lockstep`` (False) and ``advance()`` (raises ``HalStateError``): simulated time that moves only
  through ``write()``; ``advance()`` lets one period pass with the valves as they are.
- ``truth()`` (empty): the plant's ground truth per axis (``hal.truth.TruthSample``), of the same
  instant as ``read()``'s samples; only an emulated plant has one.
- ``faults()`` (every axis ""): the fault channel, per axis the device's own reason, beside the
  samples; the loop latches it as ``hal_device``. Fixed strings only.
- ``plant_faults()`` (every axis ""): what an emulated plant knows is wrong that no device reports
  (an injected stuck spool, a lost supply): the emulator's status, for an experiment's pre-flight;
  the service never reads it (it must find those from the sensors, as on the machine).
- ``reset_faults()`` (no-op): ask the devices to clear latched faults (CiA 408 fault reset); off
  the tick, before the daemon's own fault reset.
- ``status()`` (empty): diagnostics of the backend and its devices (or the emulator: counters such
  as ``watchdog_trips``), off the tick.
- ``takes_plant_options`` (False) and ``spawns_for(options)`` (False): how a run on an emulated
  plant reaches it: as options of an in-process plant, or by starting the emulator process it
  talks to (``hal.open_backend`` with a ``spawn`` option; ``hal/registry.py``).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

from hal.calibration import AxisCalibration
from hal.errors import HalConfigError, HalOpenError, HalOptionsError, HalStateError
from hal.options import PREFIX
from hal.sample import SensorSample, ValveCommand
from hal.truth import TruthSample

#: What a run on an emulated plant sets (seed, plant config and overrides, initial position).
PLANT_OPTIONS = frozenset({"plant_config", "plant_set", "seed", "initial_position_m"})


class HalBackend(ABC):
    """One connection to the devices of a set of axes.

    ``read()`` returns the newest sample of every axis without blocking; the objects are the same
    on every call (updated in place). ``write()`` sends one command per axis, in the axis order
    given at construction. A *lockstep* backend advances its plant by exactly ``sample_period_s``
    per ``write()``, and its samples carry simulated time.
    """

    #: Registry name (``embedded``, ``emulator``, ``can``).
    name: ClassVar[str] = ""
    #: True when time advances only through ``write()`` (simulation in lockstep). A plain
    #: attribute, not a ClassVar: the emulator backend decides per instance (from its options).
    lockstep: bool = False
    #: What a second master must not share with this one (a bus, a link), or None for a plant of
    #: this process's own: the daemon and the experiments lock it before ``open()``
    #: (``daemon/runtime/instance_lock.py``).
    endpoint: str | None = None
    #: The plant runs in this process and ``PLANT_OPTIONS`` are this backend's own options.
    takes_plant_options: ClassVar[bool] = False

    def __init__(self, axes: Sequence[str], options: Mapping[str, Any], sample_period_s: float) -> None:
        if not axes:
            raise ValueError("a HAL backend needs at least one axis")
        self.axes: tuple[str, ...] = tuple(axes)
        self.options = dict(options)
        self.sample_period_s = float(sample_period_s)
        self.is_open = False
        self._closed = False
        self._no_faults: tuple[str, ...] = ("",) * len(self.axes)
        #: Event counters (frames, time-outs, ...) a backend keeps for diagnostics; empty when none.
        self.counters: dict[str, int] = {}
        self._owned: list = []  # closers of what the opener started for this backend (an emulator process)

    # -- options ---------------------------------------------------------------------------------
    @classmethod
    def parse_options(cls, axes: Sequence[str], options: Mapping[str, Any], sample_period_s: float) -> Any:
        """Validate ``options`` for these axes and period without any I/O, and return them resolved
        (whatever the backend keeps). Raises ``HalOptionsError`` naming each bad option. A backend's
        constructor calls this, and ``validate_options`` (``hydrotrack check-config``) calls it too:
        one code path, so a config that checks OK never fails at start-up for a reason this names.
        The base accepts anything (a backend without options)."""
        return dict(options)

    @classmethod
    def validate_options(cls, axes: Sequence[str], options: Mapping[str, Any],
                         sample_period_s: float) -> list[tuple[str, str]]:
        """Every problem ``parse_options`` finds, as (field path, reason); empty when the options are good.
        ``spawn`` is not the backend's own: ``hal.open_backend`` takes it off (plant options for the
        emulator it starts) before the backend sees the rest."""
        own = {k: v for k, v in options.items() if k != "spawn"}
        try:
            cls.parse_options(axes, own, sample_period_s)
        except HalOptionsError as err:
            return list(err.errors)
        except HalConfigError as err:
            return [(PREFIX, str(err))]
        return []

    # -- lifecycle -------------------------------------------------------------------------------
    @abstractmethod
    def open(self) -> None:
        """Reach the devices and start sampling. Raises ``HalOpenError``."""

    @abstractmethod
    def read(self) -> Sequence[SensorSample]:
        """Newest sample per axis, never blocking. Raises ``HalLinkError`` when the link is lost."""

    @abstractmethod
    def write(self, commands: Sequence[ValveCommand]) -> None:
        """Send one valve command per axis. Raises ``HalLinkError`` when the link is lost."""

    @abstractmethod
    def safe(self) -> None:
        """Drive every valve to its safe output now. Must not raise on a lost link."""

    @abstractmethod
    def close(self) -> None:
        """Safe output, then release every resource. Idempotent."""

    @abstractmethod
    def calibration(self, axis: str) -> AxisCalibration:
        """The raw-to-SI conversion this backend applies to ``axis``."""

    # -- optional capabilities (defaults: not supported) -------------------------------------------
    @classmethod
    def spawns_for(cls, options: Mapping[str, Any]) -> bool:
        """True when, with ``options``, this backend would talk to an emulator that the opener can
        start for the run (``hal.open_backend(..., {"spawn": plant options})``)."""
        return False

    def advance(self) -> None:
        """Lockstep only: one period passes with the valves as they are (safe after ``safe()``)."""
        raise HalStateError(f"{self.name} backend: no lockstep stepping")

    def truth(self) -> Sequence[TruthSample]:
        """Ground truth per axis, updated in place with every new sample; empty when there is none.
        The first call may subscribe (off the tick); later calls return the same objects."""
        return ()

    def faults(self) -> Sequence[str]:
        """Per axis, the device's own fault reason ("" when healthy). Called every tick: return a
        preallocated sequence of fixed strings, never format."""
        return self._no_faults

    def plant_faults(self) -> Sequence[str]:
        """Per axis, the emulated plant's own known condition ("" when none, always on a machine)."""
        return self._no_faults

    # An optional capability with a harmless default (a backend without latched faults needs no
    # override), so deliberately not abstract.
    def reset_faults(self) -> None:  # noqa: B027
        """Ask the devices to clear their latched faults (off the tick). Default: nothing latched."""

    def status(self) -> Mapping[str, Any]:
        """Diagnostics off the tick (counters, device states, the emulator's status)."""
        return {}

    def own(self, closer) -> None:
        """Have ``close()`` call ``closer()`` last (the opener's emulator process, a truth feed)."""
        self._owned.append(closer)

    def _release(self) -> None:
        """For ``close()``: run the owned closers, newest first, once."""
        owned, self._owned = self._owned, []
        for closer in reversed(owned):
            closer()

    # -- helpers ---------------------------------------------------------------------------------
    def _should_open(self) -> bool:
        """For ``open()``: False when already open (idempotent), raises once closed (no reuse)."""
        if self.is_open:
            return False
        if self._closed:
            raise HalOpenError(f"{self.name} backend: cannot reopen a closed backend")
        return True

    def _require_open(self) -> None:
        if not self.is_open:
            raise HalStateError(f"HAL backend {self.name!r} is not open")

    def __enter__(self) -> HalBackend:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
