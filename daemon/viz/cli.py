"""``hydrotrack viz [--connect ENDPOINT]``: the live view beside a running daemon (a side process).

Exit codes: 0 stopped by a signal or after --seconds; 2 a config, option or token-file error, or
the [viz] extra missing; 3 Zenoh could not connect.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path


def add_viz_parsers(sub, add_config: Callable[[argparse.ArgumentParser], None]) -> None:
    v = sub.add_parser("viz", help="live view of a running daemon: Foxglove WebSocket server and an operator page",
                       description="Subscribes to the daemon's Zenoh telemetry, events and status (a side "
                                   "process: the daemon does not know it is there) and serves them to Foxglove "
                                   "(ws://HOST:8765, layout config/foxglove-layout.json) and as an operator page "
                                   "(http://HOST:8766). Example: hydrotrack viz --connect tcp/127.0.0.1:7447")
    add_config(v)
    v.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help="Zenoh endpoint of the daemon (default: its listen endpoints from the config); repeatable")
    v.add_argument("--zenoh-config", type=Path, default=None, metavar="FILE",
                   help="client Zenoh JSON5 config (credentials); default: zenoh.client_config_file")
    v.add_argument("--host", default="127.0.0.1",
                   help="address both servers listen on (default 127.0.0.1: this computer only)")
    v.add_argument("--foxglove-port", type=int, default=8765,
                   help="Foxglove WebSocket port (default 8765; 0: any free)")
    v.add_argument("--no-foxglove", action="store_true", help="serve only the operator page")
    v.add_argument("--http-port", type=int, default=8766, help="operator page port (default 8766; 0: any free)")
    v.add_argument("--rate-hz", type=float, default=50.0, help="operator page update rate, Hz (default 50)")
    v.add_argument("--token-file", type=Path, default=None, metavar="FILE",
                   help="command token (first line, >= 16 characters) that enables the page's enable, disable, "
                        "reset and controller buttons; default $HYDROTRACK_VIZ_TOKEN; none: read-only")
    v.add_argument("--seconds", type=float, default=None, help="stop after this long, s (default: until SIGTERM)")
    v.add_argument("--wait-s", type=float, default=10.0,
                   help="how long to keep trying to reach the daemon's Zenoh endpoint at start, s (default 10)")
    v.set_defaults(func=cmd_viz)


def cmd_viz(args: argparse.Namespace) -> int:
    import asyncio

    from daemon.config import load_config
    from daemon.viz.app import read_token, serve

    for mod, pkg in (("aiohttp", "aiohttp"), ("foxglove", "foxglove-sdk")):
        if mod == "foxglove" and args.no_foxglove:
            continue
        try:
            __import__(mod)
        except ImportError:
            print(f"hydrotrack viz: needs {pkg}: pip install 'hydrotrack[viz]'", file=sys.stderr)
            return 2
    try:
        token = read_token(args.token_file)
    except (OSError, ValueError, IndexError) as exc:
        print(f"hydrotrack viz: {exc}", file=sys.stderr)
        return 2
    if args.host not in ("127.0.0.1", "localhost", "::1"):
        print(f"hydrotrack viz: warning: listening on {args.host}, reachable from other computers", file=sys.stderr)
    cfg = load_config(args.config)
    from daemon.net.client import DaemonClient
    from daemon.net.session import NetError

    deadline = time.monotonic() + max(0.0, args.wait_s)
    while True:  # started beside the daemon (a unit, make demo), it may come up first: keep trying a while
        try:
            client = DaemonClient(cfg, args.connect, args.zenoh_config)
            break
        except NetError as exc:
            if time.monotonic() >= deadline:
                print(f"hydrotrack viz: {exc}", file=sys.stderr)
                return 3
            time.sleep(0.5)
    try:
        return asyncio.run(serve(client, host=args.host, http_port=args.http_port,
                                 foxglove_port=None if args.no_foxglove else args.foxglove_port, token=token,
                                 rate_hz=args.rate_hz, seconds=args.seconds))
    except (OSError, RuntimeError) as exc:  # a port in use (aiohttp: OSError; the Foxglove SDK: RuntimeError)
        print(f"hydrotrack viz: cannot listen: {exc}", file=sys.stderr)
        return 2
    finally:
        client.close()
