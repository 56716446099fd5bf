"""Moved to ``plant_emulator.process`` (the emulator's side owns starting it); kept as an alias for
the callers of this name until the layout pass retires it. The experiments reach the CAN face through
``hal.open_backend`` (``spawn``), and its ground truth through the ``can`` backend's ``truth()``."""

from plant_emulator.process import LOCKSTEP_TIMEOUTS, CanEmulator, can_emulator_process, can_server_args  # noqa: F401
