"""Best-effort real-time setup for the loop thread: try each privilege, report plainly, never raise.

SCHED_FIFO, CPU affinity and mlockall need privileges that a container or a developer's machine
may refuse; the daemon must run (worse) without them, and say exactly what it got. Each step is
tried on its own and gives one ``RtItem``: granted or not, and why (errno text for a refusal).

Call it from the loop thread itself: on Linux the scheduler policy, affinity and timer slack set
with pid 0 belong to the calling thread only, and threads it creates afterwards inherit them, so
start helper threads (Zenoh, CAN notifier) *before*, or they will compete at the loop's priority.

PLACEMENT (docs/realtime.md): with ``cpus``, the loop thread is pinned there and every other thread
of the process, alive at that moment, is moved off them (``isolation``: to ``helper_cpus``, by
default every CPU the process may use but the loop's). A thread inherits its creator's affinity,
so what the other threads start later (Zenoh's runtime adds threads on demand, a companion or an
emulator process spawned by the main thread) stays off the loop's CPUs too; the loop thread starts
nothing. The garbage collector has no thread: a collection runs in whichever thread allocates past
the threshold, and the tick leaves nothing allocated (tests/daemon/runtime/test_tick_cost.py), so
collections run in the other threads, on their CPUs (holding the GIL while they do: gc.freeze below
keeps that short). A process started before the loop (a companion) is placed by whoever starts
it: ``keep_threads_off(cpus, pid)``.

MEMORY LOCKING: ``mlockall(MCL_CURRENT)`` from the loop thread, after start-up, and *not*
``MCL_FUTURE``. The loop thread is started last (``Daemon.start_loop``): by then the HAL, the loop
with its telemetry ring, Zenoh, the control socket and the recorder exist and every module is
imported, so the call locks (and, being mlockall, faults in) every page the tick can touch: its
stack, the interpreter's heap, the ring, the libraries' code. What comes later is not locked. We
chose that over ``MCL_FUTURE`` because ``MCL_FUTURE`` locks *every* later mapping of *any* thread:
each new thread's whole stack and malloc arena, each transient buffer of a request or a payload.
That made locked memory a function of what clients do (issue 10: 200 idle control connections,
one thread each, locked 1.6 GB and faulted the axes), and once ``RLIMIT_MEMLOCK`` is finite, as
the unit sets it, a mapping past the limit fails (ENOMEM) in whichever thread asked, the loop
included. What ``MCL_CURRENT`` gives up: memory the process maps after start-up can be faulted in
on first touch. For the tick that is a minor fault (a zeroed page, microseconds, no disk: the
target has no swap), and only when it outgrows the interpreter's existing pools, which a steady
tick (floats from the free lists, rows into the preallocated ring) does not. Locked memory is
measured by ``bench/control_socket.py`` (VmLck at rest and with 200 clients) and bounded by
``tests/daemon/runtime/test_control_socket.py``. Helper threads get small stacks
(``set_helper_stack_size``) so the ones alive at ``mlockall`` time lock 1 MiB each, not 8 MB,
and malloc keeps two arenas (``limit_malloc_arenas``), not one 64 MB reservation per thread.

GC choice: ``gc.freeze()`` moves every object that exists after start-up into a permanent
generation that no collection traverses again, so a collection costs only what was allocated
since. We keep the collector *enabled* (thresholds raised for the older generations) rather than
``gc.disable()``: a tick is meant to create no cycles, but one that does (a caught exception keeps
a traceback -> frame -> locals cycle) would then leak for the life of the daemon. Young collections
over post-freeze objects cost microseconds; ``gc_disable=True`` is there for measurements.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
from dataclasses import asdict, dataclass, field

MCL_CURRENT = 1
MCL_FUTURE = 2
PR_SET_TIMERSLACK = 29
HELPER_STACK_BYTES = 1 << 20  # see set_helper_stack_size
MALLOC_ARENAS = 2  # see limit_malloc_arenas
M_ARENA_MAX = -8  # glibc <malloc.h>
GC_THRESHOLDS = (700, 100, 1000)  # gen0 as default (short, frequent passes); older ones rarer


@dataclass(slots=True)
class RtItem:
    name: str
    granted: bool
    detail: str
    requested: bool = True  # False: the caller did not ask for it (not a refusal)


@dataclass(slots=True)
class RtReport:
    items: list[RtItem] = field(default_factory=list)

    def add(self, name: str, granted: bool, detail: str, requested: bool = True) -> None:
        self.items.append(RtItem(name, granted, detail, requested))

    def granted(self, name: str) -> bool:
        return any(i.name == name and i.granted for i in self.items)

    def as_dict(self) -> dict:
        return {"items": [asdict(i) for i in self.items]}

    def format(self) -> str:
        return "\n".join(f"  {i.name:<12} {_status(i):<9} {i.detail}" for i in self.items)


def _status(item: RtItem) -> str:
    return "granted" if item.granted else ("REFUSED" if item.requested else "not asked")


def _errno_text(exc: OSError) -> str:
    return f"errno {exc.errno} {os.strerror(exc.errno) if exc.errno else exc}"


def _libc():
    return ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)


def _sched_fifo(report: RtReport, priority: int) -> None:
    try:
        lo, hi = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)
        prio = min(max(priority, lo), hi)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
        got = os.sched_getscheduler(0) == os.SCHED_FIFO
        detail = f"SCHED_FIFO priority {os.sched_getparam(0).sched_priority} (asked {priority})"
        report.add("sched_fifo", got, detail + _rt_throttle_note())
    except (OSError, AttributeError) as exc:
        text = _errno_text(exc) if isinstance(exc, OSError) else str(exc)
        report.add("sched_fifo", False, f"SCHED_FIFO {priority}: {text}; running SCHED_OTHER")


def setup_helper_threads(priority: int) -> RtReport:
    """SCHED_FIFO ``priority`` (low) for the calling thread, so threads it creates inherit it.

    Why the daemon's helper threads (supervisor, control socket, recorder, publishers) get a
    real-time priority at all: under the GIL every Python thread of the process is part of the
    loop's timing. A SCHED_OTHER helper that the kernel preempts while it holds the GIL (any busy
    process on the machine can cause that) blocks the loop thread until it runs again, for many
    milliseconds on a loaded computer. Measured here: with helpers at SCHED_OTHER and the two cores
    busy, the loop missed 5 ms of samples or 20 ms of commands in 2 of 4 one-minute runs. At the
    lowest FIFO priority the helpers still yield to the loop thread (80) but not to ordinary
    processes, so a GIL holder always runs to its next release (``sys.setswitchinterval``).
    ``priority`` 0 leaves them SCHED_OTHER.
    """
    report = RtReport()
    if priority <= 0:
        report.add("helper_fifo", False, "helper threads stay SCHED_OTHER", requested=False)
        return report
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        report.add("helper_fifo", True, f"helper threads SCHED_FIFO priority {priority}")
    except (OSError, AttributeError) as exc:
        text = _errno_text(exc) if isinstance(exc, OSError) else str(exc)
        report.add("helper_fifo", False, f"SCHED_FIFO {priority} for helper threads: {text}")
    return report


def _rt_throttle_note() -> str:
    try:
        with open("/proc/sys/kernel/sched_rt_runtime_us") as f:
            runtime = int(f.read())
        return "" if runtime < 0 else f"; RT throttling {runtime} us per 1 s period applies"
    except (OSError, ValueError):
        return ""


def _affinity(report: RtReport, cpus) -> None:
    try:
        if cpus is None:
            report.add("affinity", False, f"allowed CPUs {sorted(os.sched_getaffinity(0))}", requested=False)
            return
        os.sched_setaffinity(0, set(cpus))
        report.add("affinity", True, f"pinned to CPUs {sorted(os.sched_getaffinity(0))}")
    except (OSError, ValueError, AttributeError) as exc:
        text = _errno_text(exc) if isinstance(exc, OSError) else str(exc)
        report.add("affinity", False, f"CPUs {sorted(cpus)}: {text}")


def helper_cpu_set(loop_cpus, helper_cpus=None, allowed=None) -> set[int]:
    """Where every thread but the loop's goes: ``helper_cpus`` if given, else the ``allowed`` CPUs
    (default: the calling thread's) without the loop's. Empty when no CPU is left for them."""
    if helper_cpus is not None:
        return set(helper_cpus) - set(loop_cpus)
    return set(os.sched_getaffinity(0) if allowed is None else allowed) - set(loop_cpus)


def keep_threads_off(loop_cpus, pid: int | None = None, helper_cpus=None) -> tuple[int, set[int], list[str]]:
    """Move every thread of process ``pid`` (default this one, less the calling thread) off
    ``loop_cpus``, onto ``helper_cpu_set(loop_cpus, helper_cpus)``. Returns (threads moved, the
    CPUs they went to, a refusal per thread that could not be moved). A thread that ended meanwhile
    is no refusal. Linux only (/proc/<pid>/task); raises OSError where there is none."""
    import threading

    target = helper_cpu_set(loop_cpus, helper_cpus)
    if not target:
        raise ValueError(f"no CPU left for the other threads (loop on {sorted(loop_cpus)})")
    own = threading.get_native_id() if pid is None else -1
    moved, refused = 0, []
    for name in os.listdir(f"/proc/{'self' if pid is None else pid}/task"):
        tid = int(name)
        if tid == own:
            continue
        try:
            os.sched_setaffinity(tid, target)
            moved += 1
        except ProcessLookupError:
            continue
        except OSError as exc:
            refused.append(f"thread {tid}: {_errno_text(exc)}")
    return moved, target, refused


def _isolation(report: RtReport, cpus, helper_cpus, allowed: set[int]) -> None:
    """The other threads of this process off the loop's CPUs (after ``_affinity`` pinned the loop)."""
    if cpus is None:
        report.add("isolation", False, "other threads share every CPU with the loop (no loop.cpus)",
                   requested=False)
        return
    if not report.granted("affinity"):
        report.add("isolation", False, "the loop thread is not pinned: nothing to keep the others off")
        return
    target = helper_cpu_set(cpus, helper_cpus, allowed)
    if not target:
        report.add("isolation", False, f"no CPU left for the other threads: allowed {sorted(allowed)}, "
                                       f"the loop on {sorted(cpus)}; they share the loop's")
        return
    try:
        moved, target, refused = keep_threads_off(cpus, helper_cpus=sorted(target))
    except (OSError, ValueError) as exc:
        text = _errno_text(exc) if isinstance(exc, OSError) else str(exc)
        report.add("isolation", False, f"other threads not moved: {text}")
        return
    detail = (f"{moved} other threads moved to CPUs {sorted(target)} (threads they start inherit it)"
              + (f"; refused: {'; '.join(refused)}" if refused else ""))
    report.add("isolation", not refused, detail)


def _libc_setting(report: RtReport, item: str, call: str, granted: str, fn) -> None:
    """Run ``fn(libc)`` (a libc call returning 0 on success) and report granted or the errno."""
    try:
        rc = fn(_libc())
    except (OSError, AttributeError) as exc:
        report.add(item, False, f"libc not reachable through ctypes: {exc}")
        return
    if rc == 0:
        report.add(item, True, granted)
    else:
        err = ctypes.get_errno()
        report.add(item, False, f"{call}: errno {err} {os.strerror(err)}")


def _mlockall(report: RtReport) -> None:
    """``mlockall(MCL_CURRENT)``, once, when start-up is over: see ``MEMORY LOCKING`` above."""
    _libc_setting(report, "mlockall", "mlockall(MCL_CURRENT)",
                  "MCL_CURRENT after start-up: every page mapped now (loop, heap, libraries, thread "
                  "stacks) is resident and locked; later mappings are not locked",
                  lambda libc: libc.mlockall(MCL_CURRENT))


def locked_kB(pid: int | str = "self") -> int:
    """VmLck of a process in kB (0 where /proc is not available): what ``mlockall`` holds."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmLck:"):
                    return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return 0


def limit_malloc_arenas(n: int = MALLOC_ARENAS) -> str:
    """At most ``n`` glibc malloc arenas (``mallopt(M_ARENA_MAX)``); returns what was set.

    Call before the daemon creates any thread. glibc gives each thread that contends for malloc
    its own arena, a 64 MB reservation, up to 8 per core; Zenoh's runtime threads took 13 of them,
    and ``mlockall`` counts every reservation as locked: VmLck of a running daemon with Zenoh was
    1.06 GB with the default, 277 MB with 2 arenas (``bench/control_socket.py``). Two keep the
    loop thread off the main thread's arena lock most of the time; malloc under the GIL rarely
    contends anyway."""
    try:
        rc = _libc().mallopt(M_ARENA_MAX, n)
    except (OSError, AttributeError) as exc:
        return f"malloc arenas left at the default: {exc}"
    return f"at most {n} malloc arenas" if rc == 1 else "malloc arenas left at the default (mallopt refused)"


def set_helper_stack_size(size_bytes: int = HELPER_STACK_BYTES) -> str:
    """Stacks of threads created from now on (``threading.stack_size``); returns what was set.

    Call before the daemon creates any thread. A thread's stack is mapped whole when the thread
    starts, so the ones alive at ``mlockall`` time are locked whole: 8 MB each by default, 1 MiB
    with this. 1 MiB is 4x what the deepest C recursion these threads can reach needs (``json``
    decoding refuses at the recursion limit: checked with 60 000 nested brackets on a 256 KiB
    stack), so a hostile request meets a ``RecursionError``, never a stack overflow."""
    import threading

    try:
        threading.stack_size(size_bytes)
    except (ValueError, RuntimeError) as exc:  # a platform that does not let us choose
        return f"thread stacks left at the default: {exc}"
    return f"thread stacks {size_bytes // 1024} KiB"


def _timer_slack(report: RtReport) -> None:
    """Timer slack (default 50 us) lets the kernel wake a SCHED_OTHER sleeper up to that late to
    batch wake-ups; 1 ns asks for none. SCHED_FIFO threads get no slack anyway; this is for when
    FIFO is refused."""
    _libc_setting(report, "timer_slack", "prctl(PR_SET_TIMERSLACK)", "1 ns (default 50 us)",
                  lambda libc: libc.prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(1), 0, 0, 0))


def _gc(report: RtReport, gc_disable: bool) -> None:
    gc.collect()  # start from a clean heap, so no garbage is frozen forever
    gc.freeze()
    frozen = gc.get_freeze_count()
    if gc_disable:
        gc.disable()
        report.add("gc", True, f"froze {frozen} objects; collector DISABLED (cycles now leak)")
    else:
        gc.set_threshold(*GC_THRESHOLDS)
        report.add("gc", True, f"froze {frozen} objects; collector on, thresholds {GC_THRESHOLDS}")


def setup_realtime(priority: int = 80, cpus=None, lock_memory: bool = True, gc_freeze: bool = True,
                   gc_disable: bool = False, timer_slack: bool = True, helper_cpus=None) -> RtReport:
    """Try each real-time measure for the calling thread; return what was granted and refused.
    ``cpus``: pin the calling thread there and move the process's other threads off them (to
    ``helper_cpus``, default the rest: see PLACEMENT above)."""
    report = RtReport()
    try:
        allowed = set(os.sched_getaffinity(0))  # before the pinning: what the process may use
    except (OSError, AttributeError):
        allowed = set()
    steps = (("sched_fifo", bool(priority), lambda: _sched_fifo(report, priority)),
             ("affinity", True, lambda: _affinity(report, cpus)),
             ("isolation", True, lambda: _isolation(report, cpus, helper_cpus, allowed)),
             ("mlockall", lock_memory, lambda: _mlockall(report)),
             ("timer_slack", timer_slack, lambda: _timer_slack(report)),
             ("gc", gc_freeze, lambda: _gc(report, gc_disable)))
    for name, wanted, step in steps:
        if not wanted:
            report.add(name, False, "", requested=False)
            continue
        try:
            step()
        except Exception as exc:  # noqa: BLE001 - the contract is "never raises": report and go on
            report.add(name, False, f"{type(exc).__name__}: {exc}")
    return report
