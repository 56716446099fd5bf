"""Start the plant emulator as a separate process on loopback: for a run, a test, a benchmark.

Both faces, through the one command line: ``emulator_process(...)`` starts ``python -m plant_emulator
serve --face udp`` (the UDP face, ``hal.wire``), ``can_emulator_process(...)`` starts ``python -m
plant_emulator serve --face can`` (the CAN face, a socketcand endpoint plus the UDP control
channel). Each is a context manager: it starts the process on 127.0.0.1 with ephemeral ports
(the server prints them in its JSON ``listening`` line), waits for that line with a time-out, and
always stops the process (SIGTERM, then SIGKILL).

``spawn_udp`` and ``spawn_can`` are the ``hydrotrack.hal.spawn`` entry points: ``hal.open_backend``
calls them when a backend's options say ``spawn = {plant options}``, so the process belongs to the
backend that talks to it (its ``close()`` stops it) and no caller needs to know which face it is.

The plant is configured the way the ``embedded`` backend would configure it from the same options:

- ``seed``: ``--seed N``, axis i uses ``seed + i`` (the server's convention is the embedded one);
- ``plant_config`` / ``plant_set``: ``--config`` / ``--plant-set``;
- ``initial_position_m``: the server has no option of its own for it, but the plant TOML has a
  top-level ``initial_position_m`` (the default of every ``AxisPlant``), so it is passed as one more
  ``--plant-set initial_position_m=X`` (last, so it wins). That sets every axis; a per-axis mapping
  is accepted only if every value is the same.

The valve-amplifier watchdog (and the CAN devices' time-outs) run on wall time; in lockstep they
would force the fail-safe if the client paused (GC, a loaded CI machine), and the figures would then
depend on wall time. A lockstep run therefore gets generous time-outs (``watchdog_ms`` 10 s,
``LOCKSTEP_TIMEOUTS``); the fault tests use the real ones.
"""

from __future__ import annotations

import contextlib
import json
import os
import select
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hal.backend import PLANT_OPTIONS

LOOPBACK = "127.0.0.1"


class EmulatorProcessError(RuntimeError):
    """The emulator process did not start (or said something other than "listening")."""


@dataclass(slots=True)
class EmulatorProcess:
    proc: subprocess.Popen
    host: str
    port: int
    args: list[str]
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def pid(self) -> int:
        return self.proc.pid


def _initial_position_arg(ip: float | Mapping[str, float] | None, axes: Sequence[str]) -> str | None:
    if ip is None:
        return None
    if isinstance(ip, Mapping):
        values = {float(ip[a]) for a in axes if ip.get(a) is not None}
        if not values:
            return None
        if len(values) != 1 or any(ip.get(a) is None for a in axes):
            raise ValueError("the emulator process takes one initial_position_m for every axis; "
                             f"got {dict(ip)} for axes {list(axes)}")
        (x0,) = values
    else:
        x0 = float(ip)
    return f"initial_position_m={x0!r}"  # repr: round-trips exactly through the TOML parser


def server_args(axes: Sequence[str], *, seed: int | None = None, plant_set: Sequence[str] = (),
                plant_config: str | os.PathLike[str] | None = None,
                initial_position_m: float | Mapping[str, float] | None = None, lockstep: bool = True,
                watchdog_ms: float = 10_000.0, python: str = sys.executable,
                cpus: Sequence[int] | None = None) -> list[str]:
    """``cpus``: pin the real-time emulator there (``--cpus``; beside a daemon pinned to its own CPU)."""
    args = [python, "-m", "plant_emulator", "serve", "--face", "udp", "--host", LOOPBACK, "--port", "0",
            "--axes", ",".join(axes), "--watchdog-ms", repr(float(watchdog_ms))]
    if cpus is not None:
        args += ["--cpus", ",".join(str(int(c)) for c in cpus)]
    return args + plant_args(axes, seed=seed, plant_set=plant_set, plant_config=plant_config,
                             initial_position_m=initial_position_m, lockstep=lockstep)


def plant_args(axes: Sequence[str], *, seed: int | None = None, plant_set: Sequence[str] | str = (),
               plant_config: str | os.PathLike[str] | None = None,
               initial_position_m: float | Mapping[str, float] | None = None, lockstep: bool = True) -> list[str]:
    """The plant's command-line options, shared by both emulator faces (UDP and CAN)."""
    args = ["--lockstep"] if lockstep else []
    if seed is not None:
        args += ["--seed", str(int(seed))]
    if plant_config is not None:
        args += ["--config", os.fspath(plant_config)]
    sets = [plant_set] if isinstance(plant_set, str) else list(plant_set)
    ip = _initial_position_arg(initial_position_m, axes)
    if ip is not None:
        sets.append(ip)
    for s in sets:
        args += ["--plant-set", s]
    return args


def _stop(proc: subprocess.Popen, timeout_s: float) -> None:
    if proc.poll() is None:
        try:
            proc.send_signal(signal.SIGTERM)
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
        except ProcessLookupError:
            pass
    try:
        proc.wait(timeout_s)
    except subprocess.TimeoutExpired:  # pragma: no cover - SIGKILL not reaped in time
        proc.kill()
        proc.wait()


@contextlib.contextmanager
def emulator_process(axes: Sequence[str], *, seed: int | None = None, plant_set: Sequence[str] = (),
                     plant_config: str | os.PathLike[str] | None = None,
                     initial_position_m: float | Mapping[str, float] | None = None, lockstep: bool = True,
                     watchdog_ms: float = 10_000.0, start_timeout_s: float = 15.0,
                     stop_timeout_s: float = 3.0, cpus: Sequence[int] | None = None) -> Iterator[EmulatorProcess]:
    args = server_args(axes, seed=seed, plant_set=plant_set, plant_config=plant_config,
                       initial_position_m=initial_position_m, lockstep=lockstep, watchdog_ms=watchdog_ms,
                       cpus=cpus)
    with started(args, start_timeout_s, stop_timeout_s) as (proc, info):
        yield EmulatorProcess(proc, str(info.get("host", LOOPBACK)), int(info["port"]), args, info)


@contextlib.contextmanager
def started(args: list[str], start_timeout_s: float, stop_timeout_s: float) -> Iterator[tuple[subprocess.Popen, dict]]:
    """Start an emulator face (UDP or CAN), wait for its JSON "listening" line, always stop it."""
    repo = Path(__file__).resolve().parents[1]
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(repo), env.get("PYTHONPATH", "")) if p)
    with tempfile.TemporaryFile() as err:  # stderr to a file: a pipe nobody reads could fill and block
        proc = subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=err, env=env)
        try:
            yield proc, _wait_listening(proc, start_timeout_s, err)
        finally:
            _stop(proc, stop_timeout_s)
            assert proc.stdout is not None
            proc.stdout.close()


def _wait_listening(proc: subprocess.Popen, timeout_s: float, err: Any) -> dict[str, Any]:
    assert proc.stdout is not None
    fd = proc.stdout.fileno()
    deadline = time.monotonic() + timeout_s
    buf = b""
    while b"\n" not in buf:
        left = deadline - time.monotonic()
        if left <= 0:
            raise EmulatorProcessError(f"emulator did not report 'listening' within {timeout_s:.1f} s"
                                       f"{_stderr_tail(err)}")
        ready, _, _ = select.select([fd], [], [], left)
        if not ready:
            continue
        chunk = os.read(fd, 4096)
        if not chunk:
            proc.wait(1.0)
            raise EmulatorProcessError(f"emulator exited (rc {proc.returncode}) before listening"
                                       f"{_stderr_tail(err)}")
        buf += chunk
    line = buf.split(b"\n", 1)[0]
    try:
        info = json.loads(line)
    except json.JSONDecodeError:
        raise EmulatorProcessError(f"emulator printed {line!r}, not a JSON 'listening' line") from None
    if not isinstance(info, dict) or info.get("event") != "listening" or "port" not in info:
        raise EmulatorProcessError(f"emulator printed {line!r}, not a 'listening' event")
    return info


def _stderr_tail(err: Any) -> str:
    try:
        err.seek(0)
        text = err.read().decode(errors="replace").strip()
    except (OSError, ValueError):
        return ""
    return f": {text[-2000:]}" if text else ""


#: Backend options for a lockstep experiment: wall-time watchdogs far beyond any pause of the client.
LOCKSTEP_TIMEOUTS = {"lockstep": True, "lockstep_timeout_ms": 2000.0, "valve_rpdo_timeout_ms": 10_000,
                     "heartbeat_timeout_ms": 10_000, "bus_silent_ms": 5000.0, "startup_timeout_ms": 10_000.0,
                     "sdo_timeout_ms": 2000.0}


@dataclass(slots=True)
class CanEmulator:
    proc: subprocess.Popen
    host: str
    port: int
    channel: str
    control_port: int
    args: list[str]
    info: dict[str, Any] = field(default_factory=dict)

    def backend_options(self, **overrides: Any) -> dict[str, Any]:
        """``can`` backend options that reach this emulator (socketcand), lockstep time-outs included."""
        opts: dict[str, Any] = {"interface": "socketcand", "host": self.host, "port": self.port,
                                "channel": self.channel}
        if self.info.get("lockstep"):
            opts.update(LOCKSTEP_TIMEOUTS)
        opts.update(overrides)
        return opts


def can_server_args(axes: Sequence[str], *, seed: int | None = None, plant_set: Sequence[str] = (),
                    plant_config: str | os.PathLike[str] | None = None,
                    initial_position_m: float | Mapping[str, float] | None = None, lockstep: bool = True,
                    extra: Sequence[str] = (), python: str = sys.executable) -> list[str]:
    args = [python, "-m", "plant_emulator", "serve", "--face", "can", "--host", LOOPBACK, "--port", "0",
            "--control-port", "0", "--axes", ",".join(axes)]
    return args + plant_args(axes, seed=seed, plant_set=plant_set, plant_config=plant_config,
                             initial_position_m=initial_position_m, lockstep=lockstep) + list(extra)


@contextlib.contextmanager
def can_emulator_process(axes: Sequence[str], *, seed: int | None = None, plant_set: Sequence[str] = (),
                         plant_config: str | os.PathLike[str] | None = None,
                         initial_position_m: float | Mapping[str, float] | None = None, lockstep: bool = True,
                         extra: Sequence[str] = (), start_timeout_s: float = 15.0,
                         stop_timeout_s: float = 3.0) -> Iterator[CanEmulator]:
    args = can_server_args(axes, seed=seed, plant_set=plant_set, plant_config=plant_config,
                           initial_position_m=initial_position_m, lockstep=lockstep, extra=extra)
    with started(args, start_timeout_s, stop_timeout_s) as (proc, info):
        if "control_port" not in info or info.get("interface") != "socketcand":
            raise EmulatorProcessError(f"CAN emulator printed {info!r}, not a socketcand 'listening' line")
        yield CanEmulator(proc, str(info.get("host", LOOPBACK)), int(info["port"]), str(info["channel"]),
                          int(info["control_port"]), args, info)


# -- the hydrotrack.hal.spawn entry points (hal.open_backend) -------------------------------------------

def _plant_kwargs(plant: Mapping[str, Any]) -> dict[str, Any]:
    unknown = set(plant) - PLANT_OPTIONS
    if unknown:
        raise ValueError(f"spawn: unknown plant option(s) {sorted(unknown)}; known: {sorted(PLANT_OPTIONS)}")
    ps = plant.get("plant_set") or ()
    return {"seed": plant.get("seed"), "plant_set": [ps] if isinstance(ps, str) else list(ps),
            "plant_config": plant.get("plant_config"), "initial_position_m": plant.get("initial_position_m")}


def spawn_udp(axes: Sequence[str], plant: Mapping[str, Any], options: Mapping[str, Any],
              sample_period_s: float) -> tuple[dict[str, Any], Callable[[], None]]:
    """Start the UDP emulator for one ``emulator`` backend: (options that reach it, stop).

    Lockstep: the valve watchdog at 10 s (wall time; the client may pause). Real time: 500 ms, so a
    client stalled that long (a loaded machine) sends the valve fail-safe and the loop faults the run.
    ``options["watchdog_ms"]`` sets another (``make demo``: the amplifier's real 20 ms)."""
    lockstep = bool(options.get("lockstep", True))
    watchdog_ms = float(options.get("watchdog_ms", 10_000.0 if lockstep else 500.0))
    stack = contextlib.ExitStack()
    proc = stack.enter_context(emulator_process(axes, lockstep=lockstep, watchdog_ms=watchdog_ms,
                                                **_plant_kwargs(plant)))
    reach: dict[str, Any] = {"host": proc.host, "port": proc.port, "lockstep": lockstep}
    if lockstep:
        reach["timeout_ms"] = 2000.0  # lockstep reply time-out: generous on a loaded machine
    return reach, stack.close


def spawn_can(axes: Sequence[str], plant: Mapping[str, Any], options: Mapping[str, Any],
              sample_period_s: float) -> tuple[dict[str, Any], Callable[[], None]]:
    """Start the CAN face for one ``can`` backend: (options that reach it, its truth port included; stop)."""
    lockstep = bool(options.get("lockstep", True))
    stack = contextlib.ExitStack()
    emu = stack.enter_context(can_emulator_process(axes, lockstep=lockstep, **_plant_kwargs(plant)))
    return emu.backend_options(truth_port=emu.control_port), stack.close
