"""A minimal Foxglove WebSocket protocol client for the tests (not a test module): advertise,
subscribe, binary message-data frames (opcode 1: u32 subscription id, u64 log time ns, payload)."""

from __future__ import annotations

import asyncio
import json
import struct
import time

import websockets

# The Foxglove WebSocket protocol; foxglove-sdk 0.30 negotiates it under the name foxglove.sdk.v1
# (its own binary carries only that name), older servers as foxglove.websocket.v1: offer both.
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


async def foxglove_collect(url: str, topics: set[str], until, timeout_s: float = 15.0) -> tuple[dict, dict]:
    """Subscribe to ``topics``; collect (channel topic -> [(log_time_ns, message dict)]) until
    ``until(collected)``; returns (advertised channels by topic, collected)."""
    got: dict[str, list] = {}
    async with websockets.connect(url, subprotocols=SUBPROTOCOLS, max_size=None) as ws:
        assert ws.subprotocol in SUBPROTOCOLS
        channels: dict[str, dict] = {}
        sub_topic: dict[int, str] = {}
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            raw = await asyncio.wait_for(ws.recv(), timeout=max(0.1, deadline - time.monotonic()))
            if isinstance(raw, str):
                msg = json.loads(raw)
                if msg.get("op") == "advertise":
                    new = []
                    for ch in msg["channels"]:
                        channels[ch["topic"]] = ch
                        if ch["topic"] in topics:
                            sid = len(sub_topic) + 1
                            sub_topic[sid] = ch["topic"]
                            new.append({"id": sid, "channelId": ch["id"]})
                    if new:
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
                continue
            assert raw[0] == 0x01, f"unexpected binary opcode {raw[0]}"  # message data
            sid, t_ns = struct.unpack_from("<IQ", raw, 1)
            got.setdefault(sub_topic[sid], []).append((t_ns, json.loads(raw[13:])))
            if until(got):
                break
    return channels, got
