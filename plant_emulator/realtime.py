"""Real-time set-up of an emulator face's process (UDP ``udp_face/server.py``, CAN ``can_face/server.py``).

Both ask the same, best effort, and say what they got in their "listening" line: SCHED_FIFO at
``--rt-priority`` (70 by default: on a loaded HIL computer the frames keep coming like a device's
would, and the daemon's loop thread at 80 stays ahead of it) and, with ``--cpus``, the process's
threads pinned there, so that beside a daemon pinned to its own CPU (``loop.cpus``, docs/realtime.md)
the emulator runs on the other one. Lockstep asks for neither: it has no clock of its own. The
emulator never imports the daemon, so this is its own small copy of what ``daemon/timing/rt.py``
does for the loop thread.
"""

from __future__ import annotations

import argparse
import os

DEFAULT_RT_PRIORITY = 70


def cpu_list(text: str) -> list[int]:
    """``--cpus 0`` or ``--cpus 0,2``: CPU numbers; a clean usage error otherwise."""
    try:
        cpus = [int(c) for c in text.split(",") if c.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected CPU numbers like 0 or 0,2, got {text!r}") from None
    if not cpus or any(c < 0 for c in cpus):
        raise argparse.ArgumentTypeError(f"expected CPU numbers like 0 or 0,2, got {text!r}")
    return cpus


def add_realtime_args(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--rt-priority", type=int, default=DEFAULT_RT_PRIORITY, metavar="N",
                    help=f"SCHED_FIFO priority for the real-time mode, best effort (0: do not ask; default "
                         f"{DEFAULT_RT_PRIORITY})")
    ap.add_argument("--cpus", type=cpu_list, default=None, metavar="LIST",
                    help="pin the process to these CPUs in the real-time mode, e.g. 0 (default: leave as is)")


def setup_face_realtime(priority: int, cpus: list[int] | None, lockstep: bool) -> str:
    """Ask for ``priority`` and ``cpus`` for the calling process's threads (call before starting
    any: threads inherit both). Returns what was granted and refused, for the "listening" line."""
    if lockstep:
        return "not asked (lockstep)"
    parts = []
    if priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            parts.append(f"SCHED_FIFO {priority}")
        except (OSError, AttributeError) as err:
            parts.append(f"SCHED_FIFO {priority} refused: {err}")
    else:
        parts.append("SCHED_FIFO not asked")
    if cpus is not None:
        try:
            os.sched_setaffinity(0, set(cpus))
            parts.append(f"CPUs {sorted(os.sched_getaffinity(0))}")
        except (OSError, ValueError, AttributeError) as err:
            parts.append(f"CPUs {sorted(cpus)} refused: {err}")
    return "; ".join(parts)
