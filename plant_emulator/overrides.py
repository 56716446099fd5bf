"""Dotted ``--plant-set`` overrides: ``"friction.coulomb_N=180"`` -> set one key before validation.

The value is parsed as a TOML scalar (``180``, ``1.5e6``, ``true``, ``"text"``). The path is checked
against the pydantic model tree (not only against the keys present in the file), so a key that the
file omits but the model knows can be set, and an unknown key is an error that names it.
"""

from __future__ import annotations

import copy
import tomllib
from collections.abc import Sequence
from typing import Any

from pydantic import BaseModel


class OverrideError(ValueError):
    """A ``--plant-set`` string is malformed or names no parameter."""


def parse_override(text: str) -> tuple[tuple[str, ...], Any]:
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise OverrideError(f"override {text!r} is not of the form section.key=value")
    parts = tuple(key.split("."))
    if any(not p for p in parts):
        raise OverrideError(f"override {text!r}: empty component in dotted path {key!r}")
    raw = raw.strip()
    if not raw:
        raise OverrideError(f"override {text!r}: missing value")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError as err:
        raise OverrideError(f"override {text!r}: value {raw!r} is not a TOML scalar ({err})") from None
    if isinstance(value, (dict, list)):
        raise OverrideError(f"override {text!r}: value must be a scalar, not {type(value).__name__}")
    return parts, value


def _check_path(parts: tuple[str, ...], model: type[BaseModel]) -> None:
    cls: type[BaseModel] | None = model
    for i, name in enumerate(parts):
        where = ".".join(parts[: i + 1])
        if cls is None:
            raise OverrideError(
                f"unknown plant parameter {'.'.join(parts)!r}: {'.'.join(parts[:i])!r} is not a section")
        fields = cls.model_fields
        if name not in fields:
            raise OverrideError(
                f"unknown plant parameter {where!r}; known here: {', '.join(sorted(fields))}"
            )
        ann = fields[name].annotation
        cls = ann if isinstance(ann, type) and issubclass(ann, BaseModel) else None
    if cls is not None:
        raise OverrideError(f"plant parameter {'.'.join(parts)!r} is a section, not a value")


def apply_overrides(data: dict[str, Any], overrides: Sequence[str], model: type[BaseModel]) -> dict[str, Any]:
    """Return a deep copy of ``data`` with each override applied (later ones win)."""
    if isinstance(overrides, str):
        overrides = [overrides]
    out = copy.deepcopy(data)
    for text in overrides:
        parts, value = parse_override(text)
        _check_path(parts, model)
        node = out
        for name in parts[:-1]:
            child = node.get(name)
            if not isinstance(child, dict):
                child = {}
                node[name] = child
            node = child
        node[parts[-1]] = value
    return out
