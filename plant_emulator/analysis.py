"""What the daemon's design tools may ask of the plant model, through ``hal.plant_model()``.

The stability certificate (``daemon/control/certificate.py``) and its plots linearise the plant's own
equations. They reach them through the ``hydrotrack.plant_model`` entry point, the way a backend is
reached through ``hydrotrack.hal``, so the dependency rule ``daemon -> hal <- plant_emulator`` holds
for them too: the daemon names the capability, never this package.
"""

from __future__ import annotations

from plant_emulator.linear import linearise
from plant_emulator.params import load_plant_params

__all__ = ["linearise", "load_plant_params"]
