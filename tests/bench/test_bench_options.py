"""The benchmarks measure what the service runs: the loop clock's busy-wait tail and the emulator
backend's tick I/O are the service's unless the command line asks for others (issue 13: the
benchmark used to run without a tail whatever the configuration said)."""

from __future__ import annotations

from bench.__main__ import parse_args
from daemon.config import load_config
from hal.backends.emulator import EmulatorBackend


def test_by_default_the_benchmarks_run_the_services_busy_wait_and_tick_io():
    names, opts = parse_args(["loop-emulator"])
    assert names == ["loop-emulator"]
    service = load_config(None, []).loop.busy_wait_s  # what `hydrotrack run` loads here
    assert service > 0.0, "the service's default has a busy-wait tail (config/hydrotrack.toml)"
    assert opts.busy_wait() == service
    assert opts.tick_socket is None and EmulatorBackend.use_tick_socket  # None: the backend's default


def test_the_command_line_overrides_them():
    _, opts = parse_args(["loop-emulator", "--busy-wait-us", "0", "--socket-methods"])
    assert opts.busy_wait() == 0.0
    assert opts.tick_socket is False
    _, opts = parse_args(["loop-emulator", "--busy-wait-us", "250"])
    assert abs(opts.busy_wait() - 250e-6) < 1e-12
