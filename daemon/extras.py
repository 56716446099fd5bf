"""Optional dependencies (pip extras): a clear message instead of a traceback when one is missing.

``matplotlib`` is the ``[plots]`` extra: the experiments' PNG figures and the demo's plot. Without
it every command still runs and writes its data (CSV, JSON); the figures are skipped with one line
on stderr saying how to get them (``pip install 'hydrotrack[plots]'``).
"""

from __future__ import annotations

import importlib
import sys
from types import ModuleType


class MissingExtra(ImportError):
    """A command needs an optional dependency that is not installed; the message says which extra."""

    def __init__(self, module: str, extra: str, what: str) -> None:
        super().__init__(f"{module} is not installed ({what}); pip install 'hydrotrack[{extra}]'")
        self.module, self.extra, self.what = module, extra, what


def require(module: str, extra: str, what: str) -> ModuleType:
    """``importlib.import_module(module)``, or ``MissingExtra`` naming the extra to install."""
    try:
        return importlib.import_module(module)
    except ImportError:
        raise MissingExtra(module, extra, what) from None


_warned: set[str] = set()


def optional(module: str, extra: str, what: str) -> ModuleType | None:
    """The module, or None after saying once on stderr what is skipped and how to get it."""
    try:
        return require(module, extra, what)
    except MissingExtra:
        if module not in _warned:
            _warned.add(module)
            print(f"hydrotrack: skipped {what}: {module} is not installed; pip install 'hydrotrack[{extra}]'",
                  file=sys.stderr)
        return None
