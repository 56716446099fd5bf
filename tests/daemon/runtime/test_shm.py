"""The shared-memory rings between the real-time process and its companion (daemon/runtime/shm.py).

A producer faster than its consumer: the lossy rings count exactly the items lost and never return
a torn one (the producer is a real second process); the mailbox refuses when full and loses
nothing; a segment of another layout version, another shape or another pin table is refused.
"""

from __future__ import annotations

import multiprocessing as mp
import secrets
import time

import numpy as np
import pytest

from daemon.runtime import shm
from daemon.runtime.shm import MessageQueue, MessageRing, ShmLayoutError
from daemon.runtime.shm_telemetry import SharedTelemetryRing
from tests.support import shm_writer

pytestmark = pytest.mark.timeout(60)


def _name(tag: str) -> str:
    return f"hydrotrack-test-{tag}-{secrets.token_hex(4)}"


@pytest.fixture
def ring():
    r = MessageRing(_name("ring"), create=True, slots=8, slot_bytes=4096 + 8)
    yield r
    r.close()


def test_a_lapped_reader_counts_exactly_the_items_it_lost(ring):
    for k in range(20):
        ring.put(shm_writer.item(k))
    items, cursor, lost = ring.read(0)
    # One slot of slack (the writer may be writing the next one): the newest 7 of 20 survive.
    assert [int.from_bytes(i[:8], "little") for i in items] == list(range(13, 20))
    assert lost == 13 and cursor == 20 and ring.lost == 13
    ring.put(shm_writer.item(20))
    items, cursor, lost = ring.read(cursor)
    assert len(items) == 1 and lost == 0 and cursor == 21


def test_a_reader_lapped_while_it_copies_drops_what_may_be_torn(ring, monkeypatch):
    """The writer laps the reader between its first look at the count and the end of its copy:
    the items it may have overwritten are counted lost, not returned."""
    for k in range(5):
        ring.put(shm_writer.item(k))
    real_copy = ring._copy

    def copy_while_the_writer_runs_on(r: int) -> bytes:
        if r == 0:  # the writer runs on while the reader copies item 0: 8 more items
            for k in range(5, 13):
                ring.put(shm_writer.item(k))
        return real_copy(r)

    monkeypatch.setattr(ring, "_copy", copy_while_the_writer_runs_on)
    items, cursor, lost = ring.read(0)
    monkeypatch.undo()
    # After the copy 13 were written: items 0..5 may be overwritten (13 - 8 + 1 = 6). The read had
    # copied 0..4: all dropped as lost; item 5 is counted by the next read, which starts at 6.
    assert lost == 5 and cursor == 5 and items == []
    items, cursor, lost2 = ring.read(cursor)
    assert [int.from_bytes(i[:8], "little") for i in items] == list(range(6, 13)) and lost2 == 1
    assert ring.lost == 6 == 13 - len(items)


def _consume_items(name: str, n: int, slow_s: float) -> tuple[list[int], int]:
    reader = MessageRing(name)
    cursor, got, deadline = 0, [], time.monotonic() + 30
    try:
        while cursor < n and time.monotonic() < deadline:
            items, cursor, _ = reader.read(cursor, max_items=3)
            for raw in items:
                k = int.from_bytes(raw[:8], "little")
                assert raw == shm_writer.item(k), f"torn item after {k}"
                got.append(k)
            time.sleep(slow_s)
        return got, reader.lost
    finally:
        reader.close()


@pytest.mark.parametrize("slow_s", [0.0, 0.0005])
def test_a_faster_producer_process_never_tears_an_item_and_every_loss_is_counted(slow_s):
    n = 20000
    ring = MessageRing(_name("mp"), create=True, slots=16, slot_bytes=shm_writer.ITEM_BYTES + 8)
    try:
        writer = mp.get_context("spawn").Process(target=shm_writer.write_items, args=(ring.name, n))
        writer.start()
        try:
            # The writer laps the 16-slot ring before the first read, so the lapping path is taken
            # however quick the reader is on this machine.
            while ring.written < 3 * 16 and writer.is_alive():
                time.sleep(0.0005)
            got, lost = _consume_items(ring.name, n, slow_s)
        finally:
            writer.join(30)
    finally:
        ring.close()
    assert writer.exitcode == 0
    assert got == sorted(got) and len(set(got)) == len(got)  # in order, none twice
    # The counter is exact: every item is either received or counted lost.
    assert len(got) + lost == n, (len(got), lost)
    assert lost > 0  # the producer did outrun the consumer: the test exercised the lapping path


def test_a_faster_tick_process_never_tears_a_telemetry_row_and_every_lost_row_is_counted():
    axes = ("x", "y")
    n = 30000
    ring = SharedTelemetryRing(_name("tel"), axes, 64, create=True)
    try:
        writer = mp.get_context("spawn").Process(target=shm_writer.write_rows, args=(ring.name, axes, n))
        writer.start()
        reader = SharedTelemetryRing(ring.name, axes)
        cursor = received = lost_total = 0
        deadline = time.monotonic() + 30
        # Let the writer lap the 64-row ring before the first read, so the lapping path is taken
        # whatever the machine's speed (a quick reader kept up with it on the CI machine).
        while reader.written < 3 * 64 and writer.is_alive() and time.monotonic() < deadline:
            time.sleep(0.0005)
        try:
            while cursor < n and time.monotonic() < deadline:
                rows, cursor, lost = reader.read(cursor, max_rows=16)
                lost_total += lost
                received += rows.shape[0]
                if rows.shape[0]:
                    # every row whole (all its columns one value) and the rows consecutive
                    assert (rows == rows[:, :1]).all(), "a torn telemetry row"
                    assert np.array_equal(rows[:, 0], np.arange(cursor - rows.shape[0], cursor))
            reader.close()
        finally:
            writer.join(30)
    finally:
        ring.close()
    assert writer.exitcode == 0
    assert received + lost_total == n and lost_total > 0


def test_a_telemetry_reader_lapped_while_it_copies_drops_the_rows_that_may_be_torn():
    """As the event ring's: the tick runs on while the reader copies; the rows it may have
    overwritten are dropped and counted, and the next read counts the rest."""
    axes = ("x", "y")
    ring = SharedTelemetryRing(_name("lap"), axes, 8, create=True)

    def write(k0: int, k1: int) -> None:
        for k in range(k0, k1):
            o = ring.row_offset()
            for c in range(ring.row_len):
                ring.buffer[o + c] = float(k)
            ring.commit()

    class LappedWhileCopying(SharedTelemetryRing):
        looks = 0

        @property
        def written(self) -> int:  # the second look is the after-copy check: the tick ran 8 rows meanwhile
            self.looks += 1
            if self.looks == 2:
                write(5, 13)
            return super().written

    try:
        write(0, 5)
        reader = LappedWhileCopying(ring.name, axes)
        rows, cursor, lost = reader.read(0)
        # 13 written after the copy: rows 0..5 may be overwritten; the read held 0..4, all dropped.
        assert rows.shape == (0, ring.row_len) and lost == 5 and cursor == 5
        rows, cursor, lost = reader.read(cursor)
        assert rows[:, 0].tolist() == [6.0, 7.0, 8.0, 9.0, 10.0, 11.0, 12.0] and lost == 1 and cursor == 13
        reader.close()
    finally:
        ring.close()


def test_the_mailbox_refuses_when_full_and_loses_nothing():
    q = MessageQueue(_name("q"), create=True, slots=4, slot_bytes=64)
    try:
        other = MessageQueue(q.name)  # the consumer, attached as the daemon's face thread is
        assert [q.put(b"m%d" % k) for k in range(6)] == [True] * 4 + [False] * 2
        assert q.refused == 2 == other.refused
        assert [other.get() for _ in range(5)] == [b"m0", b"m1", b"m2", b"m3", None]
        assert q.put(b"after") and other.get() == b"after"
        with pytest.raises(ValueError, match="exceeds"):
            q.put(b"x" * 57)  # a slot holds 64 - 8 bytes
        other.close()
    finally:
        q.close()


def test_a_segment_of_another_layout_version_is_refused_with_both_versions():
    q = MessageQueue(_name("v"), create=True, slots=2, slot_bytes=64)
    try:
        q._seg.words[1] = shm.LAYOUT_VERSION + 1  # as a daemon of a newer install would have written it
        with pytest.raises(ShmLayoutError, match=rf"layout version {shm.LAYOUT_VERSION + 1}, this program reads "
                                                 rf"version {shm.LAYOUT_VERSION}"):
            MessageQueue(q.name)
        q._seg.words[1] = shm.LAYOUT_VERSION
        q._seg.words[0] = 0
        with pytest.raises(ShmLayoutError, match="not a hydrotrack segment"):
            MessageQueue(q.name)
        q._seg.words[0] = shm.MAGIC
        with pytest.raises(ShmLayoutError, match="holds a message queue, not a message ring"):
            MessageRing(q.name)
        again = MessageQueue(q.name)  # the right version attaches
        assert again.slots == 2
        again.close()
    finally:
        q.close()


def test_a_telemetry_ring_of_another_pin_table_is_refused():
    ring = SharedTelemetryRing(_name("pins"), ("x", "y"), 16, create=True)
    try:
        with pytest.raises(ShmLayoutError, match="pin table"):
            SharedTelemetryRing(ring.name, ("x",))
        ring._w[5] ^= 1  # the column-name CRC of another field table, same width
        with pytest.raises(ShmLayoutError, match="CRC"):
            SharedTelemetryRing(ring.name, ("x", "y"))
    finally:
        ring.close()


def test_the_telemetry_ring_carries_the_anchor_and_the_companions_cursor():
    from daemon.timing.anchor import TimeAnchor

    ring = SharedTelemetryRing(_name("anchor"), ("x", "y"), 16, create=True)
    try:
        reader = SharedTelemetryRing(ring.name, ("x", "y"))
        assert reader.anchor is None
        ring.anchor = TimeAnchor(1_797_000_000_000_000_000, 123_456, False, 7)
        assert reader.anchor == ring.anchor
        for _ in range(14):
            ring.commit()
        reader.track("zenoh-telemetry", 0)  # the companion 14 rows behind: > 3/4 of 16
        assert ring.backpressure()
        ring.clear_remote()  # the face thread, when the companion died
        assert not ring.backpressure()
        reader.close()
    finally:
        ring.close()
