"""``python -m bench [name ...]``: run the named benchmarks (default all), print figures.

cyclictest (Debian rt-tests) is the yardstick for the latency benchmark: when it is missing and
we are root with apt-get, it is installed here, so ``make bench`` works on a fresh machine;
otherwise we say it is missing and the latency benchmark reports our loop alone.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import pkgutil
import shutil
import subprocess
import sys

import bench
from bench import BENCHMARKS, DEFAULTS, BenchOptions


def _load_all() -> None:
    for mod in pkgutil.iter_modules(bench.__path__):
        if not mod.name.startswith("_"):
            importlib.import_module(f"bench.{mod.name}")


def ensure_cyclictest() -> None:
    if shutil.which("cyclictest"):
        return
    if os.geteuid() == 0 and shutil.which("apt-get"):
        print("cyclictest missing: installing Debian package rt-tests", file=sys.stderr, flush=True)
        env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
        for cmd in (["apt-get", "update", "-qq"], ["apt-get", "install", "-y", "-qq", "rt-tests"]):
            if subprocess.run(cmd, env=env, stdout=subprocess.DEVNULL).returncode != 0:
                break
    if not shutil.which("cyclictest"):
        print("cyclictest missing (apt-get install rt-tests as root): our loop is measured alone",
              file=sys.stderr)


def parse_args(argv: list[str] | None = None) -> tuple[list[str], BenchOptions]:
    """The benchmarks to run and their options (``argparse`` exits on a bad command line)."""
    _load_all()
    p = argparse.ArgumentParser(prog="python -m bench", description=__doc__.splitlines()[0])
    p.add_argument("names", nargs="*", metavar="name",
                   help=f"benchmarks to run (default: {', '.join(DEFAULTS)}; by name only: "
                        f"{', '.join(n for n in BENCHMARKS if n not in DEFAULTS)})")
    p.add_argument("--seconds", type=float, default=20.0, help="wall time of each benchmark (default 20)")
    p.add_argument("--busy-wait-us", type=float, default=None,
                   help="busy-wait tail of the loop clock (default: the service's, loop.busy_wait_s)")
    p.add_argument("--json", action="store_true", help="print one JSON object {name: figures}")
    p.add_argument("--no-placement", dest="placement", action="store_false",
                   help="loop-emulator: leave the loop, the emulator and cyclictest unpinned")
    p.add_argument("--socket-methods", dest="tick_socket", action="store_const", const=False, default=None,
                   help="loop-emulator: the emulator backend's tick I/O through the socket methods, not TickSocket")
    args = p.parse_args(argv)
    unknown = [n for n in args.names if n not in BENCHMARKS]
    if unknown:
        p.error(f"unknown benchmark(s) {', '.join(unknown)}; known: {', '.join(BENCHMARKS)}")
    busy_wait_s = None if args.busy_wait_us is None else args.busy_wait_us * 1e-6
    return args.names or list(DEFAULTS), BenchOptions(seconds=args.seconds, busy_wait_s=busy_wait_s,
                                                      as_json=args.json, placement=args.placement,
                                                      tick_socket=args.tick_socket)


def main(argv: list[str] | None = None) -> int:
    names, opts = parse_args(argv)
    if {"latency", "loop-idle", "loop-emulator"} & set(names):
        ensure_cyclictest()
    results = {}
    for name in names:
        if not opts.as_json:
            print(f"== {name}", flush=True)
        results[name] = BENCHMARKS[name](opts)
    if opts.as_json:
        print(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
