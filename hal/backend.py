"""The backend interface every way of reaching the machine implements.

Modelled on python-can's ``BusABC``: a small surface, many implementations, picked by name.
Lifecycle: ``open()`` once, then per tick ``read()`` and ``write()``, ``safe()`` whenever the daemon
wants the valves at their safe output, ``close()`` once (it calls ``safe()`` first).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

from hal.calibration import AxisCalibration
from hal.errors import HalConfigError, HalOpenError, HalOptionsError, HalStateError
from hal.sample import SensorSample, ValveCommand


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

    def __init__(self, axes: Sequence[str], options: Mapping[str, Any], sample_period_s: float) -> None:
        if not axes:
            raise ValueError("a HAL backend needs at least one axis")
        self.axes: tuple[str, ...] = tuple(axes)
        self.options = dict(options)
        self.sample_period_s = float(sample_period_s)
        self.is_open = False
        self._closed = False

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
        """Every problem ``parse_options`` finds, as (field path, reason); empty when the options are good."""
        try:
            cls.parse_options(axes, options, sample_period_s)
        except HalOptionsError as err:
            return list(err.errors)
        except HalConfigError as err:
            return [("hal.options", str(err))]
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
