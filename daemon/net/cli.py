"""``hydrotrack target|status|watch|record|enable|disable|reset|controller|gains``: talk to a running
daemon over Zenoh (client mode, to the daemon's listen endpoints from the config), or with
``--via socket`` over its local control socket (every verb but ``watch`` and ``record``, which need
the telemetry stream only Zenoh carries; ``target --wait`` needs Zenoh's events likewise).

Exit codes (``daemon/exit_codes.py``, the same for both ways): 0 done; 1 the daemon refused (target
rejected or aborted, command not ok, a gap in a recording); 2 a usage or config error; 3 no daemon
answered (nothing on the socket, or Zenoh could not connect); 4 the answer did not come from the
daemon alone (another Zenoh session answered on its keys: see ``daemon/net/client.py`` for what is
checked, and ``--daemon-id``).

``--connect ENDPOINT`` overrides where to connect; ``--zenoh-config FILE`` (or the config's
``zenoh.client_config_file``) is the client's Zenoh JSON5, e.g. the credentials of an ACL
deployment.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

from daemon.exit_codes import FAILED, NOT_THE_DAEMON, UNREACHABLE, USAGE

NO_DAEMON = UNREACHABLE
REFUSED = FAILED


def _add_common(p: argparse.ArgumentParser, add_config: Callable[[argparse.ArgumentParser], None],
                via: bool = True) -> None:
    add_config(p)
    if via:
        p.add_argument("--via", choices=("zenoh", "socket"), default="zenoh",
                       help="how to reach the daemon: zenoh (default; the network interface) or socket "
                            "(the local control socket, works with the network down)")
        p.add_argument("--socket", default=None, metavar="PATH",
                       help="--via socket: the control socket (default: loop.control_socket, else "
                            "$RUNTIME_DIRECTORY/control.sock, else /tmp/hydrotrack-<machine>.sock)")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help="Zenoh endpoint of the daemon, e.g. tcp/127.0.0.1:7447 (default: its listen endpoints "
                        "from the config); repeatable")
    p.add_argument("--zenoh-config", type=Path, default=None, metavar="FILE",
                   help="client Zenoh JSON5 config (credentials); default: zenoh.client_config_file")
    p.add_argument("--timeout-s", type=float, default=3.0, metavar="S",
                   help="how long to wait for a reply, s (default 3)")
    p.add_argument("--daemon-id", default=None, metavar="ZID",
                   help="the daemon's Zenoh id (lowercase hex, in its status as zenoh_id): take replies only from "
                        "it (default: zenoh.daemon_id; unset, two answering sessions are refused)")


def add_net_parsers(sub, add_config: Callable[[argparse.ArgumentParser], None]) -> None:
    t = sub.add_parser("target", help="send a target to the running daemon; --wait for in_position",
                       description="Send one target (a position per axis) to the running daemon. It is checked as "
                                   "any target is (finite, inside the soft limits less the margin, a sane move "
                                   "time) and planned as a quintic move.",
                       epilog="examples:\n  hydrotrack target 0.15 0.12 --wait\n"
                              "  hydrotrack target 0.10 0.10 --move-time-s 0.5 --via socket")
    _add_common(t, add_config)
    t.add_argument("positions_m", nargs="+", type=float, metavar="POS_M",
                   help="one position in metres per configured axis, in config order (e.g. X Y)")
    t.add_argument("--id", default=None, help="target id (default: a new one)")
    t.add_argument("--move-time-s", type=float, default=None, metavar="S",
                   help="duration of the move, s (default: planned from the velocity and acceleration limits)")
    t.add_argument("--max-velocity-m-per-s", type=float, default=None, metavar="M_PER_S",
                   help="cap on the move's velocity, m/s (zenoh only)")
    t.add_argument("--wait", action="store_true",
                   help="wait for in_position (or aborted/fault) and print it (zenoh only: needs the events)")
    t.add_argument("--wait-timeout-s", type=float, default=None, metavar="S",
                   help="how long --wait waits, s (default: the planned move time + 5 s)")
    t.add_argument("--json", action="store_true", help="print the answer (and the final event) as JSON")
    t.set_defaults(func=cmd_target)

    s = sub.add_parser("status",
                       help="the running daemon's status (config file, machine and axis states, faults, timing)",
                       epilog="examples:\n  hydrotrack status\n  hydrotrack status --via socket --json")
    _add_common(s, add_config)
    s.add_argument("--json", action="store_true", help="print the status as JSON")
    s.set_defaults(func=cmd_status)

    w = sub.add_parser("watch", help="live terminal view of every axis (telemetry and status over Zenoh)",
                       description="A live table of every axis (position, desired, error, velocity, current, "
                                   "pressures, force) and the faults, redrawn in place on a terminal; one frame "
                                   "after another into a pipe.",
                       epilog="example:\n  hydrotrack watch --connect tcp/127.0.0.1:7447 --refresh-hz 5")
    _add_common(w, add_config, via=False)
    w.add_argument("--seconds", type=float, default=None, metavar="S",
                   help="stop after this long, s (default: until Ctrl-C)")
    w.add_argument("--refresh-hz", type=float, default=10.0, metavar="HZ", help="redraws per second, Hz (default 10)")
    w.set_defaults(func=cmd_watch)

    r = sub.add_parser("record", help="record every telemetry sample of every axis (and events, status) to "
                                      "MCAP (default) or CSV",
                       description="Subscribe to the binary telemetry of every axis for a while and write one row "
                                   "per tick and axis (MCAP: also the events and the status); reports lost batches "
                                   "and missing rows (exit 1 if any).",
                       epilog="examples:\n  hydrotrack record --seconds 10 --out run.mcap\n"
                              "  hydrotrack record --seconds 10 --out run.csv")
    _add_common(r, add_config, via=False)
    r.add_argument("--seconds", type=float, required=True, metavar="S", help="how long to record, s")
    r.add_argument("--out", type=Path, required=True, metavar="FILE.mcap|FILE.csv", help="the file to write")
    r.add_argument("--format", choices=("mcap", "csv"), default=None,
                   help="file format (default: from the --out suffix, mcap when it is neither)")
    r.set_defaults(func=cmd_record)

    for name, text in (("enable", "enable the axes (or --axis A)"), ("disable", "disable the axes (or --axis A)"),
                       ("reset", "reset latched faults (or --axis A)")):
        c = sub.add_parser(name, help=f"{text} of the running daemon",
                           epilog=f"examples:\n  hydrotrack {name}\n  hydrotrack {name} --axis x --via socket")
        _add_common(c, add_config)
        c.add_argument("--axis", default=None, metavar="AXIS", help="one axis by name (default: every axis)")
        c.add_argument("--json", action="store_true", help="print the reply as JSON")
        c.set_defaults(func=cmd_axis_command, command_name=name)

    k = sub.add_parser("controller", help="select the control law of the running daemon (axes at rest)",
                       epilog="example:\n  hydrotrack controller afc")
    _add_common(k, add_config)
    k.add_argument("kind", choices=("pd", "afc"), help="pd (position + velocity) or afc (acceleration feedback)")
    k.add_argument("--json", action="store_true", help="print the reply as JSON")
    k.set_defaults(func=cmd_controller)

    g = sub.add_parser("gains", help="the running daemon's gains per axis",
                       epilog="example:\n  hydrotrack gains --via socket")
    _add_common(g, add_config)
    g.set_defaults(func=cmd_gains)


# -- plumbing -------------------------------------------------------------------------------------
def _client(args):
    from daemon.config import load_config

    cfg = load_config(args.config)
    if getattr(args, "via", "zenoh") == "socket":
        from daemon.runtime.control_socket import default_socket_path
        from daemon.runtime.socket_client import SocketClient

        return cfg, SocketClient(Path(args.socket) if args.socket else default_socket_path(cfg), args.timeout_s)
    from daemon.net.client import DaemonClient

    return cfg, DaemonClient(cfg, args.connect, args.zenoh_config, timeout_s=args.timeout_s,
                             daemon_id=args.daemon_id)


def _run(args, body: Callable) -> int:
    import re

    from daemon.net.client import AmbiguousReply, ForeignReply
    from daemon.net.config import ZENOH_ID_PATTERN
    from daemon.runtime.socket_client import SocketUnreachable

    if args.daemon_id is not None and not re.fullmatch(ZENOH_ID_PATTERN, args.daemon_id):
        print(f"hydrotrack {args.command}: --daemon-id: {args.daemon_id!r} is not a Zenoh id "
              "(1 to 32 lowercase hex digits, no leading zero)", file=sys.stderr)
        return USAGE

    if getattr(args, "via", "zenoh") == "socket":
        unreachable: tuple[type[Exception], ...] = (SocketUnreachable,)
    else:
        from daemon.net.session import NetError

        unreachable = (NetError, SocketUnreachable)
    try:
        cfg, client = _client(args)
    except unreachable as exc:
        print(f"hydrotrack {args.command}: {exc}", file=sys.stderr)
        return NO_DAEMON
    try:
        return body(cfg, client)
    except (AmbiguousReply, ForeignReply) as exc:
        print(f"hydrotrack {args.command}: REFUSED, NOT THE DAEMON'S ANSWER: {exc}", file=sys.stderr)
        return NOT_THE_DAEMON
    except unreachable as exc:
        print(f"hydrotrack {args.command}: {exc}", file=sys.stderr)
        return NO_DAEMON
    finally:
        client.close()


def _print_reply(reply: dict, as_json: bool, what: str) -> int:
    if as_json:
        print(json.dumps(reply, indent=2))
    elif reply.get("ok"):
        rest = {k: v for k, v in reply.items() if k != "ok"}
        print(f"{what}: ok" + (f" {json.dumps(rest)}" if rest else ""))
    else:
        print(f"{what}: refused: {reply.get('error') or reply}", file=sys.stderr)
    return 0 if reply.get("ok") else REFUSED


# -- commands -------------------------------------------------------------------------------------
def cmd_axis_command(args) -> int:
    def body(cfg, client) -> int:
        a = {"axis": args.axis} if args.axis else None
        return _print_reply(client.command(args.command_name, a), args.json, args.command_name)

    return _run(args, body)


def cmd_controller(args) -> int:
    return _run(args, lambda cfg, client: _print_reply(client.command("controller", {"kind": args.kind}),
                                                       args.json, f"controller {args.kind}"))


def cmd_gains(args) -> int:
    def body(cfg, client) -> int:
        reply = client.command("gains")
        print(json.dumps(reply, indent=2))
        return 0 if reply.get("ok") else REFUSED

    return _run(args, body)


def cmd_status(args) -> int:
    def body(cfg, client) -> int:
        st = client.status()
        print(json.dumps(st, indent=2) if args.json else format_status(st))
        return 0

    return _run(args, body)


def format_status(st: dict) -> str:
    lines = [f"machine {st.get('machine', '?')}: {st.get('state', '?')}"
             + (f"   (daemon Zenoh id {st['zenoh_id']})" if st.get("zenoh_id") else "")]
    if st.get("config_file"):
        lines.append(f"  config: {st['config_file']}")
    axes = st.get("axes")
    if isinstance(axes, dict):
        for name, a in axes.items():
            lines.append(f"  axis {name}: " + (", ".join(f"{k} {_si(k, v)}" for k, v in a.items())
                                                 if isinstance(a, dict) else str(a)))
    faults = st.get("faults") or st.get("active_faults")
    lines.append(f"  faults: {json.dumps(faults) if faults else 'none'}")
    if "loop" in st:
        lines.append(f"  loop: {_loop_line(st['loop'])}")
    net = st.get("net", {}).get("targets")
    if net:
        rej = {k: v for k, v in net.get("rejected", {}).items() if v}
        lines.append(f"  targets: received {net.get('received')}, accepted {net.get('accepted')}, "
                     f"rejected {rej or 0}")
    return "\n".join(lines)


def cmd_target(args) -> int:
    if args.via == "socket" and (args.wait or args.max_velocity_m_per_s is not None):
        print("hydrotrack target: --wait and --max-velocity-m-per-s need --via zenoh (the control socket "
              "carries no events and no velocity cap)", file=sys.stderr)
        return USAGE

    def body(cfg, client) -> int:
        axes = list(cfg.axes)
        if len(args.positions_m) != len(axes):
            print(f"hydrotrack target: give one position per axis ({', '.join(axes)}), got {len(args.positions_m)}",
                  file=sys.stderr)
            return USAGE
        tid = args.id or f"cli-{os.getpid()}-{time.time_ns() % 10**12}"
        target: dict = {"id": tid, **{f"{a}_m": v for a, v in zip(axes, args.positions_m, strict=True)}}
        if args.move_time_s is not None:
            target["move_time_s"] = args.move_time_s
        if args.max_velocity_m_per_s is not None:
            target["max_velocity_m_per_s"] = args.max_velocity_m_per_s
        done = threading.Event()
        final: list[dict] = []

        def on_event(ev: dict) -> None:
            # in_position or aborted for this target; any fault stops the machine, so it ends the wait too
            kind = ev.get("kind")
            if (ev.get("target_id") == tid and kind in ("in_position", "aborted")) or kind == "fault":
                final.append(ev)
                done.set()

        sub = client.subscribe_events(on_event) if args.wait else None
        if sub is not None:
            time.sleep(0.05)  # let the subscription reach the daemon before the target does
        answer = client.send_target(target)
        if not answer.get("accepted"):
            if args.json:
                print(json.dumps(answer, indent=2))
            else:
                print(f"target {tid} rejected ({answer.get('code')}): {answer.get('reason')}", file=sys.stderr)
            return REFUSED
        if not args.wait:
            print(json.dumps(answer, indent=2) if args.json else
                  f"target {tid} accepted{' (replanned)' if answer.get('replanned') else ''}, "
                  f"planned {answer.get('planned_duration_s', 0.0):.3f} s" +
                  (" (duplicate id: earlier answer)" if answer.get("duplicate") else ""))
            return 0
        wait_s = args.wait_timeout_s or (float(answer.get("planned_duration_s") or 0.0) + 5.0)
        if not done.wait(wait_s):
            print(f"target {tid} accepted, but no in_position within {wait_s:.1f} s", file=sys.stderr)
            return REFUSED
        ev = final[0]
        if args.json:
            print(json.dumps({"answer": answer, "event": ev}, indent=2))
        else:
            print(format_target_event(tid, ev))
        return 0 if ev.get("kind") == "in_position" else REFUSED

    return _run(args, body)


def format_target_event(tid: str, ev: dict) -> str:
    data = ev.get("data") or {}
    if ev.get("kind") == "in_position":
        t = data.get("time_to_in_position_s")
        head = f"target {tid} in position" + (f" after {t:.3f} s" if isinstance(t, (int, float)) else "")
        axes = data.get("axes")
        if isinstance(axes, dict):
            parts = []
            for name, a in axes.items():
                if isinstance(a, dict):
                    parts.append(f"{name}: " + ", ".join(f"{k} {_si(k, v)}" for k, v in a.items()))
            if parts:
                head += "; " + "; ".join(parts)
        return head
    if ev.get("kind") == "aborted":
        err = data.get("error_m")  # not_settled: how far the axis is from the target
        where = f" (axis {ev.get('axis')} {_si('error_m', err)} from the target)" if isinstance(err, float) else ""
        return f"target {tid} aborted: {data.get('reason', data)}{where}"
    return f"target {tid}: fault on axis {ev.get('axis')}: {data.get('message') or data}"


def _si(name: str, v) -> str:
    """A value for people, by the unit in its name: metres as mm, seconds as s."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return str(v)
    if name.endswith("_m"):
        return f"{v * 1e3:.3f} mm"
    if name.endswith("_s"):
        return f"{v:.3f} s"
    return f"{v:.6g}"


def cmd_watch(args) -> int:
    def body(cfg, client) -> int:
        latest: dict = {}
        status: dict = {}
        lock = threading.Lock()

        def on_tel(msg: dict) -> None:
            with lock:
                latest.update(msg)

        def on_status(msg: dict) -> None:
            with lock:
                status.clear()
                status.update(msg)

        subs = [client.subscribe_json(client.keys.telemetry_json, on_tel),
                client.subscribe_json(client.keys.status, on_status)]
        tty = sys.stdout.isatty()
        t_end = time.monotonic() + args.seconds if args.seconds else float("inf")
        period = 1.0 / max(args.refresh_hz, 0.1)
        live = None
        if tty:  # redrawn in place by rich (no clear-screen flicker), cut to the terminal's size
            from rich.live import Live

            live = Live(watch_table(client.keys.prefix, {}, {}), auto_refresh=False, screen=False,
                        vertical_overflow="crop")
            live.start()
        try:
            while time.monotonic() < t_end:
                time.sleep(min(period, max(0.0, t_end - time.monotonic())))
                with lock:
                    if live is not None:
                        live.update(watch_table(client.keys.prefix, latest, status), refresh=True)
                    else:
                        sys.stdout.write(format_watch(client.keys.prefix, latest, status) + "\n\n")
                        sys.stdout.flush()
        except KeyboardInterrupt:
            pass
        finally:
            if live is not None:
                live.stop()
            for s in subs:
                s.undeclare()
        return 0 if latest else NO_DAEMON

    return _run(args, body)


def format_watch(prefix: str, tel: dict, status: dict) -> str:
    lines = [(f"{prefix}   machine {status.get('state', '?')}   t {tel.get('t_s', float('nan')):.3f} s"
              f"   tick {tel.get('tick', '?')}")]
    axes = tel.get("axes") or {}
    if not axes:
        lines.append("  (no telemetry yet)")
    else:
        lines.append(f"  {'axis':4s} {'state':9s} {'pos mm':>9s} {'desired':>9s} {'error':>8s} {'vel mm/s':>9s} "
                     f"{'i mA':>7s} {'p_head MPa':>10s} {'p_rod MPa':>10s} {'force N':>8s}")
        for name, a in axes.items():
            try:
                lines.append(
                    f"  {name:4s} {a.get('state_name', a.get('state'))!s:9s} {a['position_m'] * 1e3:9.3f} "
                    f"{a['desired_position_m'] * 1e3:9.3f} {(a['desired_position_m'] - a['position_m']) * 1e3:8.3f} "
                    f"{a['velocity_m_per_s'] * 1e3:9.2f} {a['current_A'] * 1e3:7.2f} {a['p_head_Pa'] * 1e-6:10.3f} "
                    f"{a['p_rod_Pa'] * 1e-6:10.3f} {a['force_N']:8.1f}")
            except (KeyError, TypeError):
                lines.append(f"  {name:4s} (incomplete row)")
    faults = status.get("faults") or status.get("active_faults")
    lines.append(f"  faults: {json.dumps(faults) if faults else 'none'}")
    if "loop" in status:
        lines.append(f"  loop: {_loop_line(status['loop'])}")
    return "\n".join(lines)


_STATE_STYLE = {"FAULT": "bold white on red", "ENABLED": "green", "MOVING": "bold cyan", "DISABLED": "yellow",
                "INIT": "dim", "STOPPING": "magenta"}


def watch_table(prefix: str, tel: dict, status: dict):
    """The ``watch`` view for a terminal: a rich renderable (states and faults in colour; rich
    shrinks and folds the columns to the terminal's width)."""
    from rich.console import Group
    from rich.table import Table
    from rich.text import Text

    state = str(status.get("state", "?"))
    head = Text.assemble((prefix, "bold"), "   machine ", (state, _STATE_STYLE.get(state, "")),
                         f"   t {tel.get('t_s', float('nan')):.3f} s   tick {tel.get('tick', '?')}")
    table = Table(box=None, pad_edge=False, header_style="bold")
    for col in ("axis", "state", "pos mm", "desired mm", "error mm", "vel mm/s", "i mA", "p_head MPa",
                "p_rod MPa", "force N"):
        table.add_column(col, justify="left" if col in ("axis", "state") else "right", overflow="fold")
    for name, a in (tel.get("axes") or {}).items():
        st = str(a.get("state_name", a.get("state")))
        try:
            table.add_row(name, Text(st, _STATE_STYLE.get(st, "")), f"{a['position_m'] * 1e3:.3f}",
                          f"{a['desired_position_m'] * 1e3:.3f}",
                          f"{(a['desired_position_m'] - a['position_m']) * 1e3:.3f}",
                          f"{a['velocity_m_per_s'] * 1e3:.2f}", f"{a['current_A'] * 1e3:.2f}",
                          f"{a['p_head_Pa'] * 1e-6:.3f}", f"{a['p_rod_Pa'] * 1e-6:.3f}", f"{a['force_N']:.1f}")
        except (KeyError, TypeError):
            table.add_row(name, Text("(incomplete row)", "dim"))
    parts: list = [head, table if tel.get("axes") else Text("  (no telemetry yet)", "dim")]
    faults = status.get("faults") or status.get("active_faults")
    if faults:
        for f in faults if isinstance(faults, list) else [faults]:
            msg = (f"  fault: axis {f.get('axis')}: {f.get('code')}: {f.get('message')}" if isinstance(f, dict)
                   else f"  fault: {f}")
            parts.append(Text(msg, "bold red"))
    else:
        parts.append(Text("  faults: none", "green"))
    if "loop" in status:
        parts.append(Text(f"  loop: {_loop_line(status['loop'])}", "dim"))
    return Group(*parts)


def _loop_line(loop) -> str:
    """The loop's timing summary on one line: counters, then p50/p99/max of each histogram."""
    if not isinstance(loop, dict):
        return str(loop)
    parts = []
    for k, v in loop.items():
        if isinstance(v, dict) and "p99_us" in v:
            if v.get("count"):
                parts.append(f"{k.removesuffix('_us')} p50/p99/max {v.get('p50_us', 0):.0f}/{v['p99_us']:.0f}/"
                             f"{v.get('max_us', 0):.0f} us")
        elif not isinstance(v, (dict, list)):
            parts.append(f"{k} {v}")
    return ", ".join(parts)


def cmd_record(args) -> int:
    if (args.format or ("csv" if args.out.suffix.lower() == ".csv" else "mcap")) == "mcap":
        from daemon.recording.mcap_out import require_mcap

        missing = require_mcap("hydrotrack record")  # said before recording, not after N seconds
        if missing:
            print(missing, file=sys.stderr)
            return 2

    def body(cfg, client) -> int:
        from daemon.net.telemetry_codec import GapTracker, TelemetryDecodeError, decode_batch

        batches: dict[str, list] = {a: [] for a in cfg.axes}
        trackers = {a: GapTracker() for a in cfg.axes}
        errors: list[str] = []
        lock = threading.Lock()

        def on_batch(axis: str, data: bytes) -> None:
            try:
                b = decode_batch(data)
            except TelemetryDecodeError as exc:
                errors.append(f"{axis}: {exc}")
                return
            with lock:
                if axis in batches:
                    batches[axis].append(b)
                    trackers[axis].add(b)

        fmt = args.format or ("csv" if args.out.suffix.lower() == ".csv" else "mcap")
        events: list[dict] = []
        statuses: list[dict] = []

        def on_json(into: list):
            def cb(msg: dict) -> None:
                with lock:
                    into.append(msg)
            return cb

        from daemon.progress import TaskProgress

        subs = [client.subscribe_telemetry_bin(on_batch)]
        if fmt == "mcap":
            subs += [client.subscribe_events(on_json(events)),
                     client.subscribe_json(client.keys.status, on_json(statuses))]
        t0 = time.monotonic()
        with TaskProgress(f"record {args.out}", args.seconds, "s") as bar:
            while (left := args.seconds - (time.monotonic() - t0)) > 0:
                time.sleep(min(0.25, left) if bar.active else left)
                with lock:
                    rows = sum(t.as_dict()["rows"] for t in trackers.values())
                bar.update(min(args.seconds, time.monotonic() - t0), f"{rows} rows")
            bar.done()
        for sub in subs:
            sub.undeclare()
        with lock:
            if fmt == "mcap":
                from daemon.recording.mcap_out import write_batches_mcap

                n = write_batches_mcap(args.out, list(cfg.axes), batches, events, statuses)
            else:
                n = write_csv(args.out, list(cfg.axes), batches)
        summary = {a: t.as_dict() for a, t in trackers.items()}
        complete = all(t.seq_gaps == 0 and t.missing_rows == 0 for t in trackers.values())
        print(f"recorded {n} ticks to {args.out}; " + "; ".join(
            f"{a}: {s['rows']} rows, {s['seq_gaps']} batches lost, {s['missing_rows']} rows missing"
            for a, s in summary.items()))
        for e in errors[:5]:
            print(f"undecodable batch: {e}", file=sys.stderr)
        if n == 0:
            print(f"hydrotrack record: no telemetry on {client.keys.telemetry_bin_all} in {args.seconds:g} s",
                  file=sys.stderr)
            return NO_DAEMON
        return 0 if complete and not errors else REFUSED

    return _run(args, body)


def write_csv(path: Path, axes: list[str], batches: dict[str, list]) -> int:
    """Join the axes' batches by tick: one CSV row per tick, the ring's column names, in the
    project's one CSV format (``daemon.runtime.recorder.CsvWriter``); an axis missing at a tick
    leaves its values NaN. Float32 values, 9 significant digits (exact)."""
    import numpy as np

    from daemon.net.telemetry_codec import FIELDS
    from daemon.runtime.recorder import CsvWriter
    from daemon.runtime.telemetry import AXIS_FIELDS, columns

    nf = len(AXIS_FIELDS)
    per_axis: dict[str, dict[int, np.ndarray]] = {}
    times: dict[int, float] = {}
    for axis in axes:
        rows: dict[int, np.ndarray] = {}
        for b in batches.get(axis, []):
            ticks, t_s = b.ticks, b.t_s
            vals = b.rows[:, len(FIELDS) - nf:]
            for i in range(b.row_count):
                k = int(ticks[i])
                rows[k] = vals[i]
                times.setdefault(k, float(t_s[i]))
        per_axis[axis] = rows
    ticks_all = sorted(times)
    out = np.full((len(ticks_all), 2 + nf * len(axes)), np.nan)
    for r, k in enumerate(ticks_all):
        out[r, 0], out[r, 1] = k, times[k]
        for ai, a in enumerate(axes):
            v = per_axis[a].get(k)
            if v is not None:
                out[r, 2 + ai * nf:2 + (ai + 1) * nf] = v
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w") as f:
        CsvWriter(f, columns(axes)).write(out)
    return len(ticks_all)
