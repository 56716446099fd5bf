"""Physics of one axis of the electrohydraulic manipulator, run embedded (lockstep) or as a process.

Imports the wire formats from ``hal`` only; it never imports the controller (``daemon``).
"""

from plant_emulator.params import PlantConfigError, PlantParams, load_plant_params

__all__ = ["PlantConfigError", "PlantParams", "load_plant_params"]
