"""The loop's wall-clock anchor: where loop time 0 sits in UTC and on CLOCK_MONOTONIC.

Loop time (``t_s`` of every telemetry row and event) counts from the clock's start on
CLOCK_MONOTONIC, which is what a 1 kHz loop must use (it never steps) and what no other computer
knows. To line a run up with the vision computer's log and the journal (both UTC), the anchor
pairs the two clocks once, when the loop starts: ``utc_ns`` is the UTC instant of loop time 0,
``mono_ns`` the CLOCK_MONOTONIC instant of it. Then UTC of a row = ``utc_ns + t_s * 1e9`` without a
per-tick clock read (the tick stays lean: it never reads the wall clock).

The pairing reads CLOCK_REALTIME between two CLOCK_MONOTONIC reads and keeps the tightest of a few
tries: the error of the pair is at most half that gap (usually well under a microsecond), far
below anything a log line resolves. The anchor is not re-taken: if NTP slews the wall clock
later, UTC derived from it drifts by the slew (ppm), which is the point: loop time stays smooth.

In lockstep (simulated time) loop seconds are not wall seconds: ``simulated`` is set, ``mono_ns``
is 0 and ``utc_ns`` is only when the run started.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from datetime import UTC, datetime


@dataclass(frozen=True, slots=True)
class TimeAnchor:
    utc_ns: int          # UTC (CLOCK_REALTIME, ns since the epoch) at loop time 0
    mono_ns: int         # CLOCK_MONOTONIC (ns) at loop time 0; 0 when simulated
    simulated: bool      # lockstep: loop time is simulated time
    pair_error_ns: int   # half the monotonic gap around the wall-clock read (uncertainty of the pair)

    def utc_ns_at(self, t_s: float) -> int:
        """UTC of loop time ``t_s`` (meaningful in real time; in lockstep, start + simulated time)."""
        return self.utc_ns + round(t_s * 1e9)

    def as_json(self) -> dict:
        return {"loop_start_utc": iso_utc(self.utc_ns), "loop_start_utc_ns": self.utc_ns,
                "loop_start_mono_ns": self.mono_ns, "simulated": self.simulated,
                "pair_error_ns": self.pair_error_ns}


def iso_utc(utc_ns: int) -> str:
    """RFC 3339 with microseconds and a Z (what journald's ``--output=short-iso-precise`` lines up with)."""
    return datetime.fromtimestamp(utc_ns // 1000 / 1e6, UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


def pair_clocks(tries: int = 5) -> tuple[int, int, int]:
    """(CLOCK_REALTIME ns, CLOCK_MONOTONIC ns at the same instant, half the gap ns): best of ``tries``."""
    best = None
    for _ in range(tries):
        m0 = time.monotonic_ns()
        u = time.time_ns()
        m1 = time.monotonic_ns()
        if best is None or m1 - m0 < best[2] * 2:
            best = (u, (m0 + m1) // 2, (m1 - m0) // 2)
    assert best is not None
    return best


def anchor_for(t0_mono_ns: int | None) -> TimeAnchor:
    """The anchor of a loop whose time 0 is ``t0_mono_ns`` on CLOCK_MONOTONIC (None: simulated time,
    anchored at now)."""
    utc, mono, err = pair_clocks()
    if t0_mono_ns is None:
        return TimeAnchor(utc, 0, True, err)
    return TimeAnchor(utc - (mono - t0_mono_ns), t0_mono_ns, False, err)
