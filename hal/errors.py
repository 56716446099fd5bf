"""Typed HAL errors, in the manner of python-can's ``CanError`` family.

The daemon reacts to the class, not the message: ``HalLinkError`` means the machine can no longer be
reached and is always a fault; ``HalConfigError`` stops start-up.
"""


class HalError(Exception):
    """Base class of every error a HAL backend raises."""


class HalConfigError(HalError):
    """The backend's options are wrong (unknown backend, bad field, inconsistent axes)."""


class HalOptionsError(HalConfigError):
    """Bad ``hal.options``: ``errors`` lists (field path, reason), the path spelled as in the daemon's
    config (``hal.options.axes.x.valve.node_id``), so ``check-config`` and start-up print the same."""

    def __init__(self, errors: list[tuple[str, str]], prefix: str = "") -> None:
        self.errors = list(errors)
        super().__init__(prefix + "; ".join(f"{path}: {reason}" for path, reason in self.errors))


class HalOpenError(HalError):
    """The backend could not reach or initialise its devices."""


class HalLinkError(HalError):
    """The link to the devices was lost while running (timeouts, bus-off, process gone)."""


class HalStateError(HalError):
    """A call was made in the wrong lifecycle state (read before open, write after close)."""
