"""What the daemon's design tools may ask of the plant model, through ``hal.plant_model()``.

The stability certificate (``daemon/control/certificate.py``) and its plots linearise the plant's own
equations. They reach them through the ``hydrotrack.plant_model`` entry point, the way a backend is
reached through ``hydrotrack.hal``, so the dependency rule ``daemon -> hal <- plant_emulator`` holds
for them too: the daemon names the capability, never this package. ``robustness_variants(params)``
gives the plants a gain set must stay certified on (``plant_set`` override lists, ``variants``);
``threshold_current_A(params, force_N, sign)`` the current that breaks the rod away from rest against
``force_N`` in one direction (``deadband``: the feed-forward design's i_th is the mean of both).
"""

from __future__ import annotations

from plant_emulator.deadband import threshold_current_A
from plant_emulator.linear import linearise
from plant_emulator.params import load_plant_params
from plant_emulator.variants import robustness_variants

__all__ = ["linearise", "load_plant_params", "robustness_variants", "threshold_current_A"]
