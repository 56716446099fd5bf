"""Producers for the shared-memory ring tests, run in their own process (``multiprocessing`` spawn):
a real second process, as the daemon and its companion are, not a thread sharing the reader's GIL."""

from __future__ import annotations

from daemon.runtime.shm import MessageRing
from daemon.runtime.shm_telemetry import SharedTelemetryRing

ITEM_BYTES = 4000  # big enough that copying one is many loads, not one


def item(k: int) -> bytes:
    """Item ``k``: its number repeated, so a torn copy (two items mixed) shows."""
    return k.to_bytes(8, "little") * (ITEM_BYTES // 8)


def write_items(name: str, n: int) -> None:
    ring = MessageRing(name)
    for k in range(n):
        ring.put(item(k))
    ring.close()


def write_rows(name: str, axes: tuple[str, ...], n: int) -> None:
    """Row k: every column k (the tick writes a row column by column, as the loop does)."""
    ring = SharedTelemetryRing(name, axes)
    buf = ring.buffer
    width = ring.row_len
    for k in range(n):
        o = ring.row_offset()
        v = float(k)
        for c in range(width):
            buf[o + c] = v
        ring.commit()
    ring.close()
