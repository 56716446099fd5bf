"""Hardware abstraction layer: the contract between the daemon and whatever reaches the machine.

Imports nothing from ``daemon`` or ``plant_emulator`` (dependency direction daemon -> hal <- plant_emulator).
"""

from hal.backend import PLANT_OPTIONS, HalBackend
from hal.calibration import AxisCalibration
from hal.errors import HalConfigError, HalError, HalLinkError, HalOpenError, HalOptionsError, HalStateError
from hal.registry import (
    available,
    backend_class,
    create,
    in_process_plant,
    open_backend,
    plant_model,
    plant_options,
    register,
    spawn_emulator,
)
from hal.sample import SensorSample, ValveCommand
from hal.truth import TruthSample

__all__ = [
    "AxisCalibration",
    "HalBackend",
    "HalConfigError",
    "HalError",
    "HalLinkError",
    "HalOpenError",
    "HalOptionsError",
    "HalStateError",
    "PLANT_OPTIONS",
    "SensorSample",
    "TruthSample",
    "ValveCommand",
    "available",
    "backend_class",
    "create",
    "in_process_plant",
    "open_backend",
    "plant_model",
    "plant_options",
    "register",
    "spawn_emulator",
]
