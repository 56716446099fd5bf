"""``hydrotrack run`` (the service) and ``hydrotrack ctl ...`` (the local control socket)."""

from __future__ import annotations

import argparse
import json
import signal
import sys
from collections.abc import Callable
from pathlib import Path

import hal

from daemon.config import ConfigError, load_config


def _plant_in_process(backend: str) -> bool:
    try:
        return hal.backend_class(backend).takes_plant_options
    except hal.HalError:
        return False  # Daemon.open() reports the unknown name


def _print_config_error(exc: ConfigError) -> int:
    print(f"{exc.source}: INVALID", file=sys.stderr)
    for path, reason in exc.errors:
        print(f"  {path}: {reason}", file=sys.stderr)
    return 2


def cmd_run(args: argparse.Namespace) -> int:
    try:
        cfg = load_config(args.config, args.set)
    except ConfigError as exc:
        return _print_config_error(exc)
    from daemon.runtime.control_socket import ControlServer, default_socket_path
    from daemon.runtime.daemon import Daemon, DaemonError
    from daemon.runtime.recorder import CsvRecorder
    from daemon.runtime.script import ScriptError, ScriptRunner, load_script
    from daemon.runtime.supervisor import Supervisor
    from daemon.service.logging import configure_logging, get_logger
    from daemon.service.sdnotify import Notifier

    configure_logging(args.log_level or cfg.logging.level, cfg.logging.json_lines)
    log = get_logger("hydrotrack")
    # Read NOTIFY_SOCKET once and remove it, so no child process can speak for us.
    notifier = Notifier(unset_environment=True)
    try:
        steps = load_script(args.script) if args.script else []
    except ScriptError as err:
        log.error("invalid script", error=str(err))
        return 2
    source = str(args.config or "built-in default config/hydrotrack.toml")
    log.info("starting", config=source, machine=cfg.machine, axes=list(cfg.axes), hal=cfg.hal.backend,
             period_s=cfg.sample_period_s, systemd=notifier.enabled)
    if not _plant_in_process(cfg.hal.backend):  # a lockstep in-process plant needs no real time
        from daemon.loop.rt import setup_helper_threads

        for item in setup_helper_threads(cfg.loop.helper_priority).items:
            (log.info if item.granted or not item.requested else log.warning)(
                "real-time", item=item.name, granted=item.granted, requested=item.requested, detail=item.detail)
    daemon = Daemon(cfg, source=source)
    try:
        daemon.open()
    except DaemonError as err:
        log.error("start-up failed", error=str(err))
        notifier.status(f"start-up failed: {err}")
        return 1
    sup = Supervisor(daemon, notifier, log)
    server = recorder = runner = zsvc = None
    try:
        if cfg.zenoh.enabled:
            # After open() (the telemetry ring exists), before start_loop() (the network threads
            # must exist before the loop thread takes its SCHED_FIFO priority).
            from daemon.net.service import ZenohService
            from daemon.net.session import NetError

            try:
                zsvc = ZenohService(daemon, cfg).start()
            except NetError as err:
                log.error("start-up failed: zenoh", error=str(err))
                notifier.status(f"start-up failed: zenoh: {err}")
                return 1
            log.info("zenoh", mode=cfg.zenoh.mode, listen=list(cfg.zenoh.listen), connect=list(cfg.zenoh.connect),
                     config_file=cfg.zenoh.config_file, prefix=f"hydrotrack/{cfg.machine}")
        sock_path = Path(args.socket) if args.socket else default_socket_path(cfg)
        server = ControlServer(sock_path, daemon, cfg, log)
        server.start()
        log.info("control socket", path=str(sock_path))
        if args.record:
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
        return sup.run(args.duration_s, args.auto_enable or cfg.loop.auto_enable)
    finally:
        if runner is not None:
            runner.close()
        if zsvc is not None:
            zsvc.close()
        daemon.close()
        if recorder is not None:
            recorder.close()
        if server is not None:
            server.close()
        notifier.close()


def _socket_of(args: argparse.Namespace) -> Path:
    if args.socket:
        return Path(args.socket)
    from daemon.runtime.control_socket import default_socket_path

    return default_socket_path(load_config(args.config, args.set))


def _parse_positions(items: list[str]) -> dict[str, float]:
    out = {}
    for item in items:
        axis, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"hydrotrack ctl move: expected AXIS=METRES, got {item!r}")
        try:
            out[axis] = float(value)
        except ValueError:
            raise SystemExit(f"hydrotrack ctl move: {value!r} is not a number of metres") from None
    return out


def cmd_ctl(args: argparse.Namespace) -> int:
    from daemon.runtime.control_socket import request

    req: dict = {"cmd": args.ctl}
    if getattr(args, "axis", None):
        req["axis"] = args.axis
    if args.ctl == "controller":
        req["kind"] = args.kind
    if args.ctl == "move":
        req.update({"positions_m": _parse_positions(args.positions), "id": args.id})
        if args.move_time_s is not None:
            req["move_time_s"] = args.move_time_s
    try:
        path = _socket_of(args)
        reply = request(path, req, args.timeout_s)
    except ConfigError as exc:
        return _print_config_error(exc)
    except OSError as err:
        print(f"hydrotrack ctl: no daemon at {path}: {err}", file=sys.stderr)
        return 1
    print(json.dumps(reply, indent=2))
    return 0 if reply.get("ok") else 1


def add_runtime_parsers(sub, add_config: Callable[[argparse.ArgumentParser], None]) -> None:
    r = sub.add_parser("run", help="run the controller service (the 1 kHz loop through the configured HAL)")
    add_config(r)
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value, dotted key (hal.options.port=47111); repeatable")
    r.add_argument("--duration-s", type=float, default=None, help="stop (controlled) after this much loop time")
    r.add_argument("--script", type=Path, default=None, help="TOML of timed commands (see daemon/runtime/script.py)")
    r.add_argument("--record", type=Path, default=None, help="write every tick's telemetry to this CSV")
    r.add_argument("--socket", default=None, help="control socket path (default: see loop.control_socket)")
    r.add_argument("--auto-enable", action="store_true", help="enable every axis once it has good samples")
    r.add_argument("--log-level", default=None, help="debug, info, warning, error (default: logging.level)")
    r.set_defaults(func=cmd_run)

    c = sub.add_parser("ctl", help="command a running daemon through its local control socket")
    add_config(c)
    c.add_argument("--socket", default=None, help="control socket path (default: from the config)")
    c.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="as for run")
    c.add_argument("--timeout-s", type=float, default=5.0)
    csub = c.add_subparsers(dest="ctl", required=True)
    csub.add_parser("status", help="machine and axis states, faults, loop timing")
    csub.add_parser("gains", help="the running gains")
    for name in ("enable", "disable", "reset"):
        p = csub.add_parser(name, help=f"{name} one axis or all")
        p.add_argument("--axis", default=None)
    pc = csub.add_parser("controller", help="select the control law (axes at rest)")
    pc.add_argument("kind", choices=["pd", "afc"])
    pm = csub.add_parser("move", help="move axes: hydrotrack ctl move x=0.15 y=0.12")
    pm.add_argument("positions", nargs="+", metavar="AXIS=METRES")
    pm.add_argument("--id", default="ctl")
    pm.add_argument("--move-time-s", type=float, default=None)
    c.set_defaults(func=cmd_ctl)
