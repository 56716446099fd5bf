"""pydantic errors of a backend's options as (``hal.options.<path>``, reason), the form
``hydrotrack check-config`` prints and ``HalOptionsError`` carries."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ValidationError

PREFIX = "hal.options"


def option_path(loc: tuple[Any, ...] | list[Any]) -> str:
    return ".".join([PREFIX, *(str(p) for p in loc)])


def option_errors(exc: ValidationError, model: type[BaseModel], loc: tuple[Any, ...] = ()) -> list[tuple[str, str]]:
    """One (path, reason) per error; an unknown top-level option lists the known ones."""
    out = []
    for e in exc.errors():
        where = tuple(loc) + tuple(e["loc"])
        reason = str(e["msg"]).removeprefix("Value error, ")
        if e["type"] == "extra_forbidden":
            reason = "unknown option" + (f"; known: {', '.join(model.model_fields)}" if len(e["loc"]) == 1 else "")
        out.append((option_path(where), reason))
    return out
