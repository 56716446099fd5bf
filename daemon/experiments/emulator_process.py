"""Moved to ``plant_emulator.process`` (the emulator's side owns starting it); kept as an alias for
the callers of this name until the layout pass retires it. New code imports ``plant_emulator.process``
or, better, opens its backend with ``hal.open_backend(..., {"spawn": ...})``."""

from hal import PLANT_OPTIONS  # noqa: F401
from plant_emulator.process import (  # noqa: F401
    LOOPBACK,
    EmulatorProcess,
    EmulatorProcessError,
    emulator_process,
    plant_args,
    server_args,
    started,
)
