"""Fixtures shared by several test modules."""

from __future__ import annotations

import pytest


@pytest.fixture
def started_emulators(monkeypatch):
    """Every emulator process started through ``emulator_process`` during the test (each checked to
    listen on loopback on a real port), so the test can check each is gone afterwards."""
    from plant_emulator import process as EP

    procs = []
    real = EP.emulator_process

    def spy(*a, **k):
        cm = real(*a, **k)

        class Wrap:
            def __enter__(self):
                p = cm.__enter__()
                procs.append(p)
                assert p.host == "127.0.0.1" and p.port != 0
                return p

            def __exit__(self, *exc):
                return cm.__exit__(*exc)

        return Wrap()

    monkeypatch.setattr(EP, "emulator_process", spy)
    return procs
