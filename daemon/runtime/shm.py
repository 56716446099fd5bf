"""Shared-memory rings between the real-time process and its companion (the network face).

Three shapes, each one ``multiprocessing.shared_memory`` segment with a header of int64 words:

* ``MessageQueue``: bounded and lossless, single producer and single consumer. ``put`` refuses
  (returns False and counts ``refused``) when the consumer has not made room: the command/target
  mailbox, where a lost request would be an unanswered caller and an overwritten one a wrong move.
* ``MessageRing``: lossy, single producer and single consumer, the producer never waits: it
  overwrites the oldest slot. The reader counts exactly what it lost (``lost``): the event ring.
* ``daemon.runtime.shm_telemetry.SharedTelemetryRing`` (same header rules): the telemetry ring the
  tick writes in place.

Header words 0..2 are ``MAGIC``, ``LAYOUT_VERSION`` and the shape's kind, then the shape's sizes,
then its counters. Attaching checks all of them and refuses a mismatch with ``ShmLayoutError``
naming the segment and both versions: a companion from another install must not misread the
daemon's memory.

Why no torn read is possible without a lock (the same argument for every shape): the producer
writes an item's bytes first and only then stores the item count (``head``/``written``), one
aligned 8-byte store; the consumer reads the count, copies the items below it, and (for the lossy
shapes, whose producer may lap it) reads the count again after the copy: an item ``r`` was safe
from overwriting during the copy only if the producer had not yet started item ``r + capacity``,
that is if ``r > written_after - capacity``. Items older than that are dropped and counted lost,
never returned. This is a seqlock over the whole ring. It relies on the stores being seen in
program order, which x86-64 (TSO) guarantees; a weakly ordered CPU (ARM) would need the counter
stores to be release/acquire atomics (a few lines of C), see docs/architecture.md.
"""

from __future__ import annotations

import contextlib
import struct
import sys
from collections.abc import Iterator
from multiprocessing import resource_tracker, shared_memory

MAGIC = 0x314D485344594848  # b"HHYDSHM1" little-endian: "this is a hydrotrack segment"
LAYOUT_VERSION = 1

KIND_QUEUE, KIND_RING, KIND_TELEMETRY = 1, 2, 3
_KIND_NAMES = {KIND_QUEUE: "message queue", KIND_RING: "message ring", KIND_TELEMETRY: "telemetry ring"}
_W_MAGIC, _W_VERSION, _W_KIND = 0, 1, 2
_LEN = struct.Struct("<q")


class ShmLayoutError(RuntimeError):
    """The segment is not the shape, or not the layout version, this program reads and writes."""


def open_segment(name: str, size: int = 0, create: bool = False) -> shared_memory.SharedMemory:
    """A segment without the resource tracker: Python < 3.13 registers every *attach* with it, and
    the tracker unlinks the segment when that process exits (bpo-39959), so a killed companion
    would delete the daemon's memory. The creator unlinks its segments itself (``close``); after a
    crash of the daemon systemd's ``RemoveIPC=yes`` removes them."""
    if sys.version_info >= (3, 13):
        return shared_memory.SharedMemory(name, create=create, size=size, track=False)  # type: ignore[call-arg,unused-ignore]
    with _untracked():
        return shared_memory.SharedMemory(name, create=create, size=size)


def unlink_segment(seg: shared_memory.SharedMemory) -> None:
    with _untracked():  # it was never registered: unregistering would make the tracker complain
        seg.unlink()


@contextlib.contextmanager
def _untracked() -> Iterator[None]:
    if sys.version_info >= (3, 13):
        yield
        return
    saved = resource_tracker.register, resource_tracker.unregister
    resource_tracker.register = resource_tracker.unregister = lambda *_a, **_k: None
    try:
        yield
    finally:
        resource_tracker.register, resource_tracker.unregister = saved


def check_header(name: str, words, kind: int, size: int, min_size: int) -> None:
    if size < min_size:
        raise ShmLayoutError(f"shared memory {name}: {size} bytes, too small for a hydrotrack header")
    if words[_W_MAGIC] != MAGIC:
        raise ShmLayoutError(f"shared memory {name} is not a hydrotrack segment (magic {words[_W_MAGIC]:#x})")
    if words[_W_VERSION] != LAYOUT_VERSION:
        raise ShmLayoutError(f"shared memory {name}: layout version {words[_W_VERSION]}, this program reads "
                             f"version {LAYOUT_VERSION}: the daemon and its companion come from different installs "
                             "(restart the service)")
    if words[_W_KIND] != kind:
        got = _KIND_NAMES.get(words[_W_KIND], f"kind {words[_W_KIND]}")
        raise ShmLayoutError(f"shared memory {name} holds a {got}, not a {_KIND_NAMES[kind]}")


class _Segment:
    """A header of ``n_words`` int64 words followed by the data; owner creates, others attach."""

    __slots__ = ("shm", "name", "owner", "buf", "words", "_hdr_bytes")

    def __init__(self, name: str, kind: int, n_words: int, data_bytes: int, create: bool) -> None:
        hdr = 8 * n_words
        self._hdr_bytes = hdr
        self.name = name
        self.owner = create
        self.shm = open_segment(name, hdr + data_bytes, create)
        buf = self.shm.buf
        assert buf is not None  # an open segment has its view
        self.buf: memoryview = buf
        self.words = self.buf[:hdr].cast("q")
        if create:
            self.words[_W_MAGIC] = MAGIC
            self.words[_W_VERSION] = LAYOUT_VERSION
            self.words[_W_KIND] = kind
        else:
            try:
                check_header(name, self.words, kind, self.shm.size, hdr)
            except ShmLayoutError:
                self.close()
                raise

    def close(self) -> None:
        """Release the views and the mapping; the owner also unlinks the name."""
        try:
            self.words.release()
        except (AttributeError, ValueError):
            pass
        try:
            self.shm.close()
        except BufferError:
            pass  # a reader still holds a view: the mapping goes with the process
        if self.owner:
            self.owner = False
            try:
                unlink_segment(self.shm)
            except FileNotFoundError:
                pass


# -- slotted segments: the mailbox and the event ring ----------------------------------------------
# Both keep their geometry in the header words after the common three: bytes per slot, slots.
_W_SLOT_BYTES, _W_SLOTS = 3, 4


def _slotted(name: str, kind: int, n_words: int, create: bool, slots: int, slot_bytes: int,
             min_slots: int) -> tuple[_Segment, int, int]:
    """Create (with ``slots`` of ``slot_bytes``) or attach a slotted segment -> (segment, slots,
    slot_bytes), the geometry read back from the header; an attached one shorter than its header
    says is refused."""
    if create and (slots < min_slots or slot_bytes < 16 or slot_bytes % 8):
        raise ValueError(f"slots >= {min_slots} and slot_bytes a multiple of 8, at least 16")
    seg = _Segment(name, kind, n_words, slots * slot_bytes if create else 0, create)
    w = seg.words
    if create:
        w[_W_SLOT_BYTES], w[_W_SLOTS] = slot_bytes, slots
    slot_bytes, slots = int(w[_W_SLOT_BYTES]), int(w[_W_SLOTS])
    if not create and seg.shm.size < 8 * n_words + slot_bytes * slots:
        seg.close()
        raise ShmLayoutError(f"shared memory {name}: {seg.shm.size} bytes, less than its header says")
    return seg, slots, slot_bytes


class _Slots:
    """Message slots of a slotted segment: slot k holds one message, its length (8 bytes) first."""

    _KIND = 0
    _WORDS = 0
    _MIN_SLOTS = 1
    _WHAT = ""

    def __init__(self, name: str, create: bool, slots: int, slot_bytes: int) -> None:
        self._seg, self.slots, self.slot_bytes = _slotted(name, self._KIND, self._WORDS, create, slots, slot_bytes,
                                                          self._MIN_SLOTS)
        self.name = name
        self.max_message_bytes = self.slot_bytes - 8

    def _check(self, data: bytes) -> None:
        if len(data) > self.max_message_bytes:
            raise ValueError(f"message of {len(data)} bytes exceeds the {self._WHAT}'s {self.max_message_bytes}")

    def _store(self, k: int, data: bytes) -> None:
        """Message ``data`` (``_check``ed) into slot ``k``; the caller publishes it after."""
        n = len(data)
        buf = self._seg.buf
        off = 8 * self._WORDS + (k % self.slots) * self.slot_bytes
        _LEN.pack_into(buf, off, n)
        buf[off + 8: off + 8 + n] = data

    def _load(self, k: int) -> bytes:
        """Slot ``k``'s message as it is now (a lossy reader validates it after)."""
        buf = self._seg.buf
        off = 8 * self._WORDS + (k % self.slots) * self.slot_bytes
        n = min(max(_LEN.unpack_from(buf, off)[0], 0), self.max_message_bytes)
        return bytes(buf[off + 8: off + 8 + n])

    def close(self) -> None:
        self._seg.close()


# -- the bounded, lossless mailbox ------------------------------------------------------------------
_Q_HEAD, _Q_TAIL, _Q_REFUSED = 5, 6, 7
_Q_WORDS = 8


class MessageQueue(_Slots):
    """Bounded SPSC queue of byte messages (each at most ``slot_bytes - 8``). ``put`` from the one
    producer, ``get`` from the one consumer; neither blocks nor allocates shared state."""

    _KIND, _WORDS, _MIN_SLOTS, _WHAT = KIND_QUEUE, _Q_WORDS, 1, "queue"

    def __init__(self, name: str, *, create: bool = False, slots: int = 32, slot_bytes: int = 65536) -> None:
        super().__init__(name, create, slots, slot_bytes)

    @property
    def refused(self) -> int:
        """Messages ``put`` refused because the queue was full (the producer's overrun counter)."""
        return int(self._seg.words[_Q_REFUSED])

    def __len__(self) -> int:
        w = self._seg.words
        return int(w[_Q_HEAD] - w[_Q_TAIL])

    def put(self, data: bytes) -> bool:
        self._check(data)
        w = self._seg.words
        head = w[_Q_HEAD]
        if head - w[_Q_TAIL] >= self.slots:
            w[_Q_REFUSED] += 1
            return False
        self._store(head, data)
        w[_Q_HEAD] = head + 1  # publish: after the bytes
        return True

    def get(self) -> bytes | None:
        w = self._seg.words
        tail = w[_Q_TAIL]
        if tail == w[_Q_HEAD]:
            return None
        data = self._load(tail)
        w[_Q_TAIL] = tail + 1  # free the slot: after the copy
        return data


# -- the lossy ring (events) ------------------------------------------------------------------------
_R_WRITTEN = 5
_R_WORDS = 6


class MessageRing(_Slots):
    """SPSC ring of byte messages; the writer overwrites the oldest, the reader counts its losses."""

    _KIND, _WORDS, _MIN_SLOTS, _WHAT = KIND_RING, _R_WORDS, 2, "ring"

    def __init__(self, name: str, *, create: bool = False, slots: int = 1024, slot_bytes: int = 4096) -> None:
        super().__init__(name, create, slots, slot_bytes)
        self.lost = 0  # reader side: items overwritten before this reader copied them, exactly

    @property
    def written(self) -> int:
        return int(self._seg.words[_R_WRITTEN])

    def put(self, data: bytes) -> None:
        self._check(data)
        w = self._seg.words
        i = w[_R_WRITTEN]
        self._store(i, data)
        w[_R_WRITTEN] = i + 1  # publish: after the bytes

    def read(self, cursor: int, max_items: int | None = None) -> tuple[list[bytes], int, int]:
        """Items since ``cursor`` -> (items, new cursor, lost). ``lost`` counts the items that were
        overwritten before (or while) they were copied; they are never returned half-written."""
        seg = self._seg
        w = seg.words
        cap = self.slots
        end = int(w[_R_WRITTEN])
        lost = 0
        oldest = end - cap + 1  # one slot of slack: the writer may be writing item `end`
        if cursor < oldest:
            lost, cursor = oldest - cursor, oldest
        if max_items is not None:
            end = min(end, cursor + max_items)
        out = [self._copy(r) for r in range(cursor, end)]
        # The writer may have lapped us while we copied: item r is intact only if r > written - cap.
        valid_from = int(w[_R_WRITTEN]) - cap + 1
        if valid_from > cursor:
            drop = min(valid_from - cursor, len(out))
            del out[:drop]
            lost += drop
            cursor += drop
        self.lost += lost
        return out, max(end, cursor), lost

    def _copy(self, r: int) -> bytes:
        """Item ``r``'s bytes as they are now (possibly being overwritten: ``read`` validates)."""
        return self._load(r)
