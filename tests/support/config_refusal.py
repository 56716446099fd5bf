"""One check for the config-refusal tables: the overrides are refused, naming the field."""

from __future__ import annotations

import pytest

from daemon.config import ConfigError, load_config


def assert_refused(sets: list[str], path: str) -> None:
    """``load_config`` with ``sets`` raises ConfigError, and one of its errors is on ``path``."""
    with pytest.raises(ConfigError) as info:
        load_config(overrides=sets)
    assert path in {p for p, _ in info.value.errors}, info.value.errors
