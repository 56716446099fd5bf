"""Benchmarks behind ``make bench`` (``python -m bench [name ...]``, default all).

A benchmark is a function ``fn(opts) -> dict`` (JSON-serialisable figures) registered with
``@benchmark("name")``. ``bench/__main__`` imports every module of this package first, so a new
benchmark is one new module here with a decorated function; nothing else to edit.
Timing figures live here, not in tests: tests check behaviour, these measure the machine.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

BENCHMARKS: dict[str, Callable[[BenchOptions], dict]] = {}
#: Benchmarks that ``make bench`` runs without names; long runs (the soak) are by name only.
DEFAULTS: list[str] = []


@dataclass(frozen=True, slots=True)
class BenchOptions:
    seconds: float = 20.0  # wall time budget of one benchmark
    busy_wait_s: float | None = None  # the loop clock's busy-wait tail; None: the service's (``busy_wait()``)
    as_json: bool = False
    placement: bool = True  # pin the loop and the emulator apart where there are CPUs for it (bench/daemon.py)
    # The emulator backend's tick I/O through TickSocket (hal/backends/tick_socket.py) or the socket
    # methods; None: the backend's default (``EmulatorBackend.use_tick_socket``), what the service runs.
    tick_socket: bool | None = None

    def busy_wait(self) -> float:
        """The busy-wait tail to run with: the one asked for, else the service's own (the
        configuration's ``loop.busy_wait_s``): the benchmarks measure what the service runs."""
        if self.busy_wait_s is not None:
            return self.busy_wait_s
        from daemon.config import load_config

        return load_config(None, []).loop.busy_wait_s


def benchmark(name: str, default: bool = True):
    def register(fn):
        if name in BENCHMARKS:
            raise ValueError(f"benchmark {name!r} registered twice")
        BENCHMARKS[name] = fn
        if default:
            DEFAULTS.append(name)
        return fn

    return register


@benchmark("latency")
def latency(opts: BenchOptions) -> dict:
    """1 kHz real-time clock vs cyclictest, alternating slices; see daemon/timing/latency_check.py."""
    from daemon.timing.latency_check import compare_with_cyclictest, format_report
    from daemon.timing.rt import setup_realtime

    rt = setup_realtime()
    result = compare_with_cyclictest(opts.seconds, 0.001, busy_wait_s=opts.busy_wait())
    result["rt"] = rt.as_dict()
    if not opts.as_json:
        print(format_report(result), flush=True)
    return result
