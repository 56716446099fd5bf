"""``hydrotrack viz``: start the Zenoh source, the Foxglove bridge and the operator page; run until
SIGTERM/SIGINT (or ``--seconds``). Prints one JSON line ``{"event": "listening", "foxglove": URL,
"page": URL}`` on stdout once both listen (the demo and the tests read it), then the two URLs for
people on stderr."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import sys
from pathlib import Path


def read_token(path: Path | None) -> str | None:
    """The command token: ``--token-file`` (first line), else ``$HYDROTRACK_VIZ_TOKEN``; None: read-only."""
    if path is not None:
        lines = path.read_text().strip().splitlines()
        token = lines[0].strip() if lines else ""
        if len(token) < 16:
            raise ValueError(f"{path}: the command token must be at least 16 characters")
        return token
    token = os.environ.get("HYDROTRACK_VIZ_TOKEN", "").strip()
    if token and len(token) < 16:
        raise ValueError("HYDROTRACK_VIZ_TOKEN: the command token must be at least 16 characters")
    return token or None


async def serve(client, *, host: str, http_port: int, foxglove_port: int | None, token: str | None,
                rate_hz: float, seconds: float | None) -> int:
    from daemon.viz.hub import Hub
    from daemon.viz.source import ZenohSource
    from daemon.viz.web import WebServer

    hub = Hub(client.axes, rate_hz)
    sinks: list = [hub]
    bridge = None
    if foxglove_port is not None:
        from daemon.viz.foxglove_bridge import FoxgloveBridge

        bridge = FoxgloveBridge(client.axes, host, foxglove_port, name=f"hydrotrack {client.keys.machine}")
        sinks.append(bridge)
    web = WebServer(hub, client, host=host, port=http_port, token=token, rate_hz=rate_hz,
                    foxglove_url=bridge.url if bridge else None)
    source = ZenohSource(client, sinks)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    try:
        await web.start()
        source.start()
        print(json.dumps({"event": "listening", "foxglove": bridge.url if bridge else None, "page": web.url,
                          "commands": token is not None}), flush=True)
        print(f"hydrotrack viz: operator page {web.url}" + (f"  Foxglove {bridge.url}" if bridge else "") +
              ("  (commands enabled: token required)" if token else "  (read-only)"), file=sys.stderr, flush=True)
        try:
            await asyncio.wait_for(stop.wait(), timeout=seconds)
        except TimeoutError:
            pass
    finally:
        source.close()
        await web.stop()
        if bridge is not None:
            bridge.close()
    print(json.dumps({"event": "stopped", "rows": {a: t.rows for a, t in source.trackers.items()},
                      "missing_rows": {a: t.missing_rows for a, t in source.trackers.items()}}), flush=True)
    return 0
