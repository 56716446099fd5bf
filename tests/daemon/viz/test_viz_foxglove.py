"""Item 5, Foxglove: the viz's Foxglove SDK WebSocket server, read by a plain Foxglove-protocol
client (``websockets``, the Foxglove WebSocket protocol's subprotocol): advertise, subscribe, binary
message-data frames (opcode 1). Every telemetry row of the daemon arrives, complete, in tick order.

Daemon side: the real ``ZenohService`` over a fake runtime whose ring a 1 kHz writer fills; viz
side: ``DaemonClient`` + ``ZenohSource`` + ``FoxgloveBridge``, as ``hydrotrack viz`` wires them.
"""

from __future__ import annotations

import asyncio
import json

import pytest

pytest.importorskip("foxglove")
pytest.importorskip("websockets")

from daemon.net.client import DaemonClient
from daemon.net.service import ZenohService
from daemon.recording import channels as C
from daemon.viz.foxglove_bridge import FoxgloveBridge
from daemon.viz.source import ZenohSource
from tests.support.foxglove_client import foxglove_collect
from tests.support.net_support import FakeHandle, RingWriter, make_cfg, row_value

pytestmark = pytest.mark.timeout(60)
def test_foxglove_client_gets_every_row_complete_and_in_order():
    h = FakeHandle(machine="testline")
    cfg = make_cfg()
    svc = ZenohService(h, cfg).start()
    client = DaemonClient(cfg, timeout_s=3.0)
    bridge = FoxgloveBridge(h.axes, "127.0.0.1", 0)
    source = ZenohSource(client, [bridge]).start()
    writer = RingWriter(h.telemetry, seconds=6.0)
    try:
        assert bridge.port != 0
        want = 1500

        def enough(got: dict) -> bool:
            return all(len(got.get(C.axis_topic(a), [])) >= want for a in h.axes)

        async def main():
            loop = asyncio.get_running_loop()
            loop.call_later(0.8, writer.start)  # rows start after the client has subscribed
            loop.call_later(1.2, lambda: h.emit("fault", None, "x", code="sensor_stale", message="test fault"))
            return await foxglove_collect(bridge.url, {"/axis/x", "/axis/y", "/events"}, enough)

        channels, got = asyncio.run(main())
    finally:
        writer.stop_event.set()
        source.close()
        bridge.close()
        client.close()
        svc.close()
    # advertised with the channel table's JSON schemas
    for topic in ("/axis/x", "/axis/y", "/events", "/status", "/faults"):
        assert topic in channels, channels.keys()
    ax = channels["/axis/x"]
    assert ax["encoding"] == "json" and ax["schemaName"] == "hydrotrack.AxisSample"
    assert json.loads(ax["schema"]) == C.AXIS_SAMPLE_SCHEMA
    for i, a in enumerate(h.axes):
        rows = got[C.axis_topic(a)]
        ticks = [m["tick"] for _, m in rows]
        assert len(ticks) >= want
        assert ticks == list(range(ticks[0], ticks[0] + len(ticks))), f"{a}: gap or disorder in the tick index"
        samples = [m["row"] for _, m in rows]
        assert samples == list(range(samples[0], samples[0] + len(samples)))
        times = [t for t, _ in rows]
        assert times == sorted(times)
        for _, m in rows[:50]:
            assert set(C.AXIS_FIELDS) | {"tick", "row", "t_s", "error_m", "state_name"} <= set(m)  # complete
            j = C.AXIS_FIELDS.index("p_head_Pa")
            assert m["p_head_Pa"] == pytest.approx(row_value(m["tick"], i, j), abs=1e-6)
            assert m["error_m"] == pytest.approx(m["desired_position_m"] - m["position_m"], abs=1e-9)
            assert m["state_name"] == "ENABLED"
    assert any(m["kind"] == "fault" for _, m in got.get("/events", []))


def _paths(node, out: list[str]) -> list[str]:
    if isinstance(node, dict):
        for k, v in node.items():
            if k in ("value", "topicPath") and isinstance(v, str):
                out.append(v)
            else:
                _paths(v, out)
    elif isinstance(node, list):
        for v in node:
            _paths(v, out)
    return out


def test_shipped_layout_is_the_generated_one_and_names_only_real_signals():
    from daemon.viz.layout import DEFAULT_PATH, build

    shipped = json.loads(DEFAULT_PATH.read_text())
    assert shipped == build(), "config/foxglove-layout.json is stale: python -m daemon.viz.layout"
    paths = _paths(shipped, [])
    topics = {"/axis/x", "/axis/y", C.EVENTS_TOPIC, C.STATUS_TOPIC, C.FAULTS_TOPIC}
    fields = set(C.AXIS_SAMPLE_SCHEMA["properties"])
    for p in paths:
        topic, _, field = p.partition(".")
        assert topic in topics, p
        if topic.startswith("/axis/"):
            assert field in fields, p
    for a in ("x", "y"):  # what commissioning an axis needs, side by side
        for f in ("position_m", "desired_position_m", "error_m", "velocity_m_per_s", "current_A", "p_head_Pa",
                  "p_rod_Pa", "force_N", "friction_N", "accel_m_per_s2", "state_name"):
            assert f"/axis/{a}.{f}" in paths
