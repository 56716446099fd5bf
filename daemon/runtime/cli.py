"""``hydrotrack ctl ...``: the verbs of the local control socket (``daemon/runtime/control_socket.py``).

``ctl`` is the older spelling of the verbs with ``--via socket`` (``hydrotrack status --via socket``);
it stays for scripts, and it is the only spelling of ``move`` with AXIS=METRES pairs. ``hydrotrack
run`` is the composition root's (``daemon/app.py``)."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path

from daemon.config import ConfigError, load_config
from daemon.exit_codes import FAILED, OK, UNREACHABLE, USAGE


def print_config_error(exc: ConfigError) -> int:
    print(f"{exc.source}: INVALID", file=sys.stderr)
    for path, reason in exc.errors:
        print(f"  {path}: {reason}", file=sys.stderr)
    return USAGE


def _socket_of(args: argparse.Namespace) -> Path:
    if args.socket:
        return Path(args.socket)
    from daemon.runtime.control_socket import default_socket_path

    return default_socket_path(load_config(args.config, args.set))


class _BadPositions(ValueError):
    pass


def _parse_positions(items: list[str]) -> dict[str, float]:
    out = {}
    for item in items:
        axis, sep, value = item.partition("=")
        if not sep:
            raise _BadPositions(f"hydrotrack ctl move: expected AXIS=METRES, got {item!r}")
        try:
            out[axis] = float(value)
        except ValueError:
            raise _BadPositions(f"hydrotrack ctl move: {value!r} is not a number of metres") from None
    return out


def cmd_ctl(args: argparse.Namespace) -> int:
    from daemon.runtime.control_socket import request

    req: dict = {"cmd": args.ctl}
    if getattr(args, "axis", None):
        req["axis"] = args.axis
    if args.ctl == "controller":
        req["kind"] = args.kind
    if args.ctl == "move":
        try:
            req.update({"positions_m": _parse_positions(args.positions), "id": args.id})
        except _BadPositions as exc:
            print(exc, file=sys.stderr)
            return USAGE
        if args.move_time_s is not None:
            req["move_time_s"] = args.move_time_s
    try:
        path = _socket_of(args)
    except ConfigError as exc:
        return print_config_error(exc)
    except OSError as err:  # a config path load_config cannot open (a directory): not "no daemon"
        print(f"hydrotrack ctl: cannot read the config {args.config}: {err}", file=sys.stderr)
        return USAGE
    try:
        reply = request(path, req, args.timeout_s)
    except (OSError, ValueError) as err:  # ValueError: a reply cut short (the daemon stopping)
        print(f"hydrotrack ctl: no daemon at {path}: {err}", file=sys.stderr)
        return UNREACHABLE
    print(json.dumps(reply, indent=2))
    return OK if reply.get("ok") else FAILED


def add_ctl_parser(sub, add_config: Callable[[argparse.ArgumentParser], None]) -> None:
    c = sub.add_parser("ctl", help="command a running daemon through its local control socket",
                       description="The local control socket's verbs (the same as status/enable/... --via "
                                   "socket, plus move with AXIS=METRES).",
                       epilog="examples:\n  hydrotrack ctl --socket /run/hydrotrack/control.sock status\n"
                              "  hydrotrack ctl move x=0.15 y=0.12 --move-time-s 0.5")
    add_config(c)
    c.add_argument("--socket", default=None, metavar="PATH", help="control socket path (default: from the config)")
    c.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value, as for run (e.g. to find the socket path)")
    c.add_argument("--timeout-s", type=float, default=5.0, metavar="S",
                   help="how long to wait for a reply, s (default 5)")
    csub = c.add_subparsers(dest="ctl", required=True, metavar="VERB")
    csub.add_parser("status", help="machine and axis states, faults, loop timing")
    csub.add_parser("gains", help="the running gains")
    for name in ("enable", "disable", "reset"):
        p = csub.add_parser(name, help=f"{name} one axis or all")
        p.add_argument("--axis", default=None, metavar="AXIS", help="one axis by name (default: every axis)")
    pc = csub.add_parser("controller", help="select the control law (axes at rest)")
    pc.add_argument("kind", choices=["pd", "afc"], help="pd (position + velocity) or afc (acceleration feedback)")
    pm = csub.add_parser("move", help="move axes: hydrotrack ctl move x=0.15 y=0.12")
    pm.add_argument("positions", nargs="+", metavar="AXIS=METRES", help="target position of an axis, m")
    pm.add_argument("--id", default="ctl", help="target id (default ctl)")
    pm.add_argument("--move-time-s", type=float, default=None, metavar="S",
                    help="duration of the move, s (default: planned from the limits)")
    c.set_defaults(func=cmd_ctl)
