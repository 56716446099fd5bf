"""The operator page's server without a browser: the command endpoint's token check (constant-time,
server side), its argument checks, the Host check against DNS rebinding, and the frames the page
gets (decimated rows, faults from events at once, targets with their outcome)."""

from __future__ import annotations

import asyncio
import json

import numpy as np
import pytest

pytest.importorskip("aiohttp")

import aiohttp

from daemon.net.keys import KeySpace
from daemon.net.telemetry_codec import decode_batch, encode_batch
from daemon.recording import channels as C
from daemon.runtime.telemetry import AXIS_PIN
from daemon.viz.hub import Hub
from daemon.viz.web import WebServer

pytestmark = pytest.mark.timeout(30)
TOKEN = "0123456789abcdef-token"


class RecordingClient:
    """The part of DaemonClient the page server uses: remembers every command it was asked to run."""

    def __init__(self) -> None:
        self.keys = KeySpace("testline")
        self.axes = ("x", "y")
        self.calls: list[tuple[str, dict | None]] = []

    def command(self, name, args=None):
        self.calls.append((name, args))
        return {"ok": True, "states": {"x": "ENABLED", "y": "ENABLED"}}


def batch(first_tick: int, n: int, axis_index: int = 0, stream_id: int = 1):
    nf = len(C.AXIS_FIELDS)
    vals = np.zeros((n, nf))
    vals[:, 0] = 0.15 + np.arange(n) * 1e-5  # desired
    vals[:, 1] = 0.15                         # measured
    vals[:, AXIS_PIN["state"]] = 3.0          # MOVING
    ticks = first_tick + np.arange(n)
    return decode_batch(encode_batch(axis_index, 2, stream_id, 0, first_tick, ticks, ticks * 1e-3, vals, 0,
                                     1_797_000_000_000_000_000, 5_000_000_000))


async def _with_server(token, body):
    hub = Hub(("x", "y"), rate_hz=50.0)
    client = RecordingClient()
    srv = WebServer(hub, client, host="127.0.0.1", port=0, token=token)
    await srv.start()
    try:
        async with aiohttp.ClientSession() as s:
            return await body(srv, hub, client, s)
    finally:
        await srv.stop()


def run(token, body):
    return asyncio.run(_with_server(token, body))


def test_commands_need_the_token_and_valid_arguments():
    async def body(srv, hub, client, s):
        url = srv.url + "/api/command"
        out = {}
        for label, headers, payload in (
                ("none", {}, {"name": "enable"}),
                ("wrong", {"Authorization": "Bearer " + TOKEN[:-1] + "X"}, {"name": "enable"}),
                ("scheme", {"Authorization": "Basic " + TOKEN}, {"name": "enable"}),
                ("ok", {"Authorization": "Bearer " + TOKEN}, {"name": "reset", "axis": "y"}),
                ("ctl", {"Authorization": "Bearer " + TOKEN}, {"name": "controller", "kind": "afc"}),
                ("badname", {"Authorization": "Bearer " + TOKEN}, {"name": "shutdown"}),
                ("badaxis", {"Authorization": "Bearer " + TOKEN}, {"name": "enable", "axis": "z"}),
                ("badkind", {"Authorization": "Bearer " + TOKEN}, {"name": "controller", "kind": "pid"})):
            async with s.post(url, json=payload, headers=headers) as r:
                out[label] = (r.status, await r.json())
        return out, list(client.calls)

    out, calls = run(TOKEN, body)
    assert out["none"][0] == out["wrong"][0] == out["scheme"][0] == 401
    assert out["ok"] == (200, {"ok": True, "states": {"x": "ENABLED", "y": "ENABLED"}})
    assert out["badname"][0] == out["badaxis"][0] == out["badkind"][0] == 400
    assert calls == [("reset", {"axis": "y"}), ("controller", {"kind": "afc"})]  # nothing else ran


def test_read_only_without_a_token_and_foreign_host_refused():
    async def body(srv, hub, client, s):
        async with s.post(srv.url + "/api/command", json={"name": "enable"},
                          headers={"Authorization": "Bearer " + TOKEN}) as r:
            ro = (r.status, await r.json())
        async with s.get(srv.url + "/", headers={"Host": "evil.example:80"}) as r:
            foreign = r.status
        async with s.get(srv.url + "/") as r:
            page = (r.status, await r.text())
        async with s.get(srv.url + "/static/vendor/uPlot.iife.min.js") as r:
            lib = (r.status, len(await r.read()))
        return ro, foreign, page, lib, list(client.calls)

    ro, foreign, page, lib, calls = run(None, body)
    assert ro[0] == 403 and "read-only" in ro[1]["error"] and calls == []
    assert foreign == 421
    assert page[0] == 200 and "uPlot.iife.min.js" in page[1]
    assert lib[0] == 200 and lib[1] > 40_000


def test_frames_carry_decimated_rows_faults_at_once_and_target_outcomes():
    async def body(srv, hub, client, s):
        async with s.ws_connect(srv.url + "/ws") as ws:
            hello = json.loads((await ws.receive()).data)
            for k in range(0, 200, 5):  # 0.2 s of 1 kHz rows in 5-row batches, both axes
                hub.on_batch("x", batch(1 + k, 5, 0))
                hub.on_batch("y", batch(1 + k, 5, 1))
            hub.on_event({"kind": "accepted", "t_s": 0.1, "target_id": "fish-1", "data": {"planned_duration_s": 0.3}})
            hub.on_event({"kind": "in_position", "t_s": 0.4, "target_id": "fish-1",
                          "data": {"time_to_in_position_s": 0.31, "axes": {"x": {"final_error_m": -7e-5},
                                                                           "y": {"final_error_m": 2e-5}}}})
            hub.on_event({"kind": "fault", "t_s": 0.5, "axis": "x",
                          "data": {"code": "sensor_stale", "message": "no fresh sample for 3 ticks"}})
            frames = []
            while len(frames) < 3:
                m = json.loads((await ws.receive()).data)
                if m["type"] == "frame":
                    frames.append(m)
            return hello, frames

    hello, frames = run(None, body)
    assert hello["type"] == "hello" and hello["axes"] == ["x", "y"] and hello["commands"] is False
    rows = [r for f in frames for r in f["rows"]["x"]]
    t = [r[0] for r in rows]
    assert 8 <= len(rows) <= 12 and t == sorted(t)  # 0.2 s at 50 Hz: one row in 20 of loop time
    assert np.allclose(np.diff(t), 0.020, atol=1.5e-3)
    f = frames[-1]
    assert f["faults"] == [{"axis": "x", "code": "sensor_stale", "message": "no fresh sample for 3 ticks", "t_s": 0.5}]
    (tgt,) = f["targets"]
    assert tgt["outcome"] == "in position" and tgt["final_error_m"] == pytest.approx(7e-5)
    assert f["latest"]["x"]["state_name"] == "MOVING" and f["time"]["loop_start_utc_ns"] == 1_797_000_000_000_000_000


def test_viz_started_before_the_daemon_waits_for_it(tmp_path):
    """A side process that comes up first (a unit, make demo) keeps trying to reach Zenoh a while."""
    import threading
    import urllib.request

    from daemon.net.service import ZenohService
    from daemon.viz.process import viz_process
    from tests.support.net_support import FakeHandle, free_port, make_cfg

    port = free_port()
    conf = tmp_path / "c.toml"
    conf.write_text(f'machine = "testline"\n[zenoh]\nlisten = ["tcp/127.0.0.1:{port}"]\n')
    h = FakeHandle(machine="testline")
    svc = ZenohService(h, make_cfg(port))
    timer = threading.Timer(1.5, svc.start)  # the daemon's Zenoh face appears 1.5 s after the viz started
    timer.start()
    try:
        with viz_process(conf, f"tcp/127.0.0.1:{port}", foxglove_port=None, extra=["--wait-s", "15"]) as v:
            with urllib.request.urlopen(v.page_url + "/api/state", timeout=5) as r:
                assert json.loads(r.read())["machine"] == "testline"
    finally:
        timer.join()
        svc.close()


def test_a_restarted_daemon_shows_at_once():
    """The viz's Zenoh client reconnects by itself; the hub must then follow the new stream's time,
    which starts again from 0, instead of waiting for it to pass the old one's."""
    hub = Hub(("x", "y"), rate_hz=50.0)
    for k in range(0, 3000, 5):  # 3 s of the first daemon
        hub.on_batch("x", batch(1 + k, 5, 0, stream_id=1))
    hub.frame()
    for k in range(0, 200, 5):  # 0.2 s of the restarted one
        hub.on_batch("x", batch(1 + k, 5, 0, stream_id=2))
    rows = hub.frame()["rows"]["x"]
    assert 8 <= len(rows) <= 12 and rows[0][0] < 0.05
