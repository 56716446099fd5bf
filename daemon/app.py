"""The composition root: ``hydrotrack run`` wires the service together.

The runtime (``daemon/runtime/``: HAL, loop, supervisor), its network face (Zenoh, ``daemon/net/``,
and the control socket, run in the companion process: ``daemon/runtime/face.py``,
``daemon/companion/``) and the recorders (``daemon/recording/``) know nothing of each other's
start-up; this module opens them in order, hands each what it needs and closes them in reverse. It sits on
the top floor (docs/architecture.md, "The dependency rule"): it may import every package, none
imports it but the CLI."""

from __future__ import annotations

import argparse
import signal
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import hal
from daemon.config import ConfigError, DaemonConfig, load_config, validate_hal
from daemon.config_locate import locate_config
from daemon.exit_codes import FAILED, USAGE
from daemon.runtime.cli import print_config_error

if TYPE_CHECKING:  # both are imported where used (the command's start-up cost)
    from daemon.recording.mcap_out import McapRecorder
    from daemon.runtime.recorder import CsvRecorder


def check_config(cfg: DaemonConfig, source: str) -> DaemonConfig:
    """Raise ``ConfigError`` with what start-up would refuse beyond the model: the HAL backend's
    option checks and the Zenoh session config (after ``load_config``). Here, at the top, because
    each check belongs to the package that owns its section (``hal``, ``daemon.net.session``)."""
    errors = validate_hal(cfg)
    if cfg.zenoh.enabled:
        from daemon.net.session import validate_zenoh  # zenoh is imported only when it is used

        errors += validate_zenoh(cfg)
    if errors:
        raise ConfigError(source, errors)
    return cfg


def _plant_in_process(backend: str) -> bool:
    try:
        return hal.backend_class(backend).takes_plant_options
    except hal.HalError:
        return False  # Daemon.open() reports the unknown name


def cmd_run(args: argparse.Namespace) -> int:
    located = locate_config(args.config)
    try:
        # The HAL's option checks too, before anything opens: the same refusal as check-config.
        cfg = check_config(load_config(located.path, args.set), str(located.path))
    except ConfigError as exc:
        return print_config_error(exc)
    from daemon.runtime.control_socket import default_socket_path
    from daemon.runtime.daemon import Daemon
    from daemon.runtime.instance_lock import InstanceLock, default_lock_dir, instance_keys
    from daemon.runtime.script import ScriptError, load_script
    from daemon.systemd.logging import configure_logging, get_logger
    from daemon.systemd.sdnotify import Notifier

    journal = {"auto": None, "on": True, "off": False}[args.journal_prefix]
    configure_logging(args.log_level or cfg.logging.level, cfg.logging.json_lines, journal=journal)
    log = get_logger("hydrotrack")
    # Before any thread exists: the stacks alive when the loop locks memory are locked whole.
    from daemon.timing.rt import limit_malloc_arenas, set_helper_stack_size

    stacks = f"{set_helper_stack_size()}; {limit_malloc_arenas()}"
    # Read NOTIFY_SOCKET once and remove it, so no child process can speak for us.
    notifier = Notifier(unset_environment=True)
    if args.record is not None and args.record.suffix.lower() not in (".csv", ".mcap"):
        print(f"hydrotrack run: --record {args.record}: the suffix names the format, .mcap or .csv", file=sys.stderr)
        return USAGE
    if args.record is not None and args.record.suffix.lower() == ".mcap":
        from daemon.recording.mcap_out import require_mcap

        missing = require_mcap(f"hydrotrack run --record {args.record}")
        if missing:
            print(missing, file=sys.stderr)
            return 2
    try:
        steps = load_script(args.script) if args.script else []
    except ScriptError as err:
        log.error("invalid script", error=str(err))
        return USAGE
    source = str(located.path)
    log.info("starting", config=source, config_from=located.origin, machine=cfg.machine, axes=list(cfg.axes),
             hal=cfg.hal.backend, period_s=cfg.sample_period_s, systemd=notifier.enabled)
    if not _plant_in_process(cfg.hal.backend):  # a lockstep in-process plant needs no real time
        from daemon.timing.rt import setup_helper_threads

        for item in setup_helper_threads(cfg.loop.helper_priority).items:
            (log.info if item.granted or not item.requested else log.warning)(
                "real-time", item=item.name, granted=item.granted, requested=item.requested, detail=item.detail)
    from daemon.runtime.face import new_base_name, sweep_stale_segments
    from daemon.runtime.shm_telemetry import SharedTelemetryRing

    stale = sweep_stale_segments()  # of daemons killed before they could remove them
    if stale:
        log.info("stale shared memory removed", segments=stale)
    face_base = new_base_name()
    # The tick writes its telemetry rows straight into shared memory, where the companion reads them.
    daemon = Daemon(cfg, source=source, telemetry=lambda axes: SharedTelemetryRing(
        f"{face_base}-tel", axes, cfg.loop.telemetry_rows, create=True))

    sock_path = Path(args.socket) if args.socket else default_socket_path(cfg)
    # One daemon per machine name, HAL endpoint and control socket: locked once the backend is built
    # and before it opens (Daemon.open's before_open) or the socket is bound, so a refused second
    # instance touches neither (daemon/runtime/instance_lock.py).
    lock_dir = default_lock_dir(cfg.loop.lock_dir)
    held: list[InstanceLock] = []

    def take_lock(backend) -> None:
        lock = InstanceLock.acquire(lock_dir, instance_keys(cfg.machine, backend.endpoint, sock_path), config=source)
        held.append(lock)
        log.info("instance lock", lock_dir=str(lock_dir), locks=lock.info["locks"], memory=stacks)

    try:
        return _run_locked(args, cfg, daemon, sock_path, steps, notifier, log, take_lock, lock_dir)
    finally:
        for lock in held:
            lock.release()


def _run_locked(args: argparse.Namespace, cfg, daemon, sock_path: Path, steps, notifier, log,
                take_lock: Callable, lock_dir: Path) -> int:
    from daemon.runtime.daemon import DaemonError
    from daemon.runtime.instance_lock import InstanceLockError
    from daemon.runtime.recorder import CsvRecorder
    from daemon.runtime.script import ScriptRunner
    from daemon.runtime.supervisor import Supervisor

    try:
        daemon.open(before_open=take_lock)
    except (InstanceLockError, OSError) as err:
        log.error("start-up refused", error=str(err), lock_dir=str(lock_dir))
        notifier.status(f"start-up refused: {err}")
        return FAILED
    except DaemonError as err:
        log.error("start-up failed", error=str(err))
        notifier.status(f"start-up failed: {err}")
        return FAILED
    sup = Supervisor(daemon, notifier, log)
    runner = face = None
    recorder: CsvRecorder | McapRecorder | None = None
    try:
        # The network face (Zenoh, the control socket) runs in the companion process, which reaches
        # the loop only through shared memory (daemon/runtime/face.py); started before the loop so
        # READY means both are up. It must be up before start_loop(): a first companion that cannot
        # start (Zenoh refused, the socket served by another process) fails the start as before.
        face = _start_face(cfg, daemon, sock_path, log, args.log_level or cfg.logging.level, args.journal_prefix)
        if not face.wait_first(face.ready_timeout_s):
            reason = face.first_failure or f"not ready within {face.ready_timeout_s:g} s"
            log.error("start-up failed: network face", error=reason)
            notifier.status(f"start-up failed: network face: {reason}")
            return FAILED
        if args.record:
            if args.record.suffix.lower() == ".mcap":
                from daemon.recording.mcap_out import McapRecorder

                recorder = McapRecorder(daemon.telemetry, args.record, daemon.lockstep, log, status=daemon.status)
                daemon.add_event_listener(recorder.on_event)
            else:
                recorder = CsvRecorder(daemon.telemetry, args.record, daemon.lockstep, log)
            recorder.start()
        if steps:
            runner = ScriptRunner(steps, daemon, log)
            runner.arm()
            runner.start()

        def on_signal(signum: int, _frame) -> None:
            sup.request_stop(signal.Signals(signum).name)

        signal.signal(signal.SIGTERM, on_signal)
        signal.signal(signal.SIGINT, on_signal)
        daemon.start_loop()
        if daemon.rt_report is not None:
            for item in daemon.rt_report.items:
                (log.info if item.granted or not item.requested else log.warning)(
                    "real-time", item=item.name, granted=item.granted, requested=item.requested, detail=item.detail)
        log.info("loop running", lockstep=daemon.lockstep, busy_wait_s=cfg.loop.busy_wait_s)
        _log_anchor(daemon, log)
        return sup.run(args.duration_s, args.auto_enable or cfg.loop.auto_enable)
    finally:
        if runner is not None:
            runner.close()
        if face is not None:
            face.close()
        daemon.close()
        if recorder is not None:
            recorder.close()
        if daemon.loop is not None:
            close_ring = getattr(daemon.loop.telemetry, "close", None)
            if close_ring is not None:
                close_ring()  # the shared segment: unlinked once nothing reads it
        notifier.close()


def _start_face(cfg: DaemonConfig, daemon, sock_path: Path, log, log_level: str, journal_prefix: str):
    """Spawn and supervise the companion (``python -m daemon.companion``) over the daemon's segments."""
    from daemon.runtime.face import FaceLink, companion_argv

    journal = {"auto": None, "on": True, "off": False}[journal_prefix]
    ring = daemon.loop.telemetry

    def argv(names, fd):
        return companion_argv(names, fd, str(sock_path), log_level, cfg.logging.json_lines, journal)

    from daemon.runtime.targets import TargetValidator

    face = FaceLink(daemon, ring.name.removesuffix("-tel"), ring.name, argv, cfg.model_dump_json().encode(), log,
                    telemetry=ring, validator=TargetValidator.from_config(cfg))
    daemon.face = face
    daemon.add_event_listener(face.on_event)
    return face.start()


def _log_anchor(daemon, log, wait_s: float = 0.5) -> None:
    """The loop's wall-clock anchor once in the journal, so its lines line up with loop time."""
    import time

    deadline = time.monotonic() + wait_s
    while daemon.telemetry.anchor is None and time.monotonic() < deadline:
        time.sleep(0.001)  # the loop thread takes it right before its first tick
    if daemon.telemetry.anchor is not None:
        log.info("time anchor", **daemon.telemetry.anchor.as_json())


RUN_DESCRIPTION = """\
Run the controller service: open the HAL, bring every axis to a safe state, run the 1 kHz loop and
serve targets and commands (Zenoh, the control socket) until SIGTERM or --duration-s; then a
controlled stop (moving axes decelerate, valves closed). Under systemd it sends READY=1 once every
axis has good samples and feeds the watchdog while the loop runs.

The config is the first of --config, $HYDROTRACK_CONFIG, /etc/hydrotrack/hydrotrack.toml and the
packaged default; the "starting" log line names the file and where it came from."""

RUN_EPILOG = """\
examples:
  hydrotrack run                                        # the packaged default: embedded plant
  hydrotrack run --config /etc/hydrotrack/hydrotrack.toml
  hydrotrack run --set hal.backend=emulator --set hal.options.port=47111 --auto-enable --record run.csv
  hydrotrack run --duration-s 5 --script moves.toml --log-level debug"""


def add_run_parser(sub, add_config: Callable[[argparse.ArgumentParser], None]) -> None:
    r = sub.add_parser("run", help="run the controller service (the 1 kHz loop through the configured HAL)",
                       description=RUN_DESCRIPTION, epilog=RUN_EPILOG)
    add_config(r)
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value, dotted key (hal.options.port=47111); repeatable")
    r.add_argument("--duration-s", type=float, default=None, metavar="S",
                   help="stop (controlled) after this much loop time, s (default: run until SIGTERM)")
    r.add_argument("--script", type=Path, default=None, metavar="FILE",
                   help="TOML of timed commands (see daemon/runtime/script.py)")
    r.add_argument("--record", type=Path, default=None, metavar="FILE.mcap|FILE.csv",
                   help="write every tick's telemetry to this file, format from the suffix (MCAP also gets "
                        "the events)")
    r.add_argument("--socket", default=None, metavar="PATH",
                   help="control socket path (default: loop.control_socket, else $RUNTIME_DIRECTORY/control.sock, "
                        "else /tmp/hydrotrack-<machine>.sock)")
    r.add_argument("--auto-enable", action="store_true", help="enable every axis once it has good samples")
    r.add_argument("--log-level", default=None, choices=("debug", "info", "warning", "error", "critical"),
                   help="log level (default: the config's logging.level)")
    r.add_argument("--journal-prefix", choices=("auto", "on", "off"), default="auto",
                   help="start each log line with its syslog priority <N> for journald: auto (when stderr is "
                        "the journal, $JOURNAL_STREAM), on, off (default auto)")
    r.set_defaults(func=cmd_run)
