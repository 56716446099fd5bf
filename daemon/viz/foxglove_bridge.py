"""Foxglove live view: the Foxglove SDK's WebSocket server (``foxglove-sdk``) with the channels of
``daemon.recording.channels``: ``/axis/<axis>`` at full rate (every tick), ``/events``,
``/status``, ``/faults``. Messages are the very bytes an MCAP recording holds, so
``config/foxglove-layout.json`` serves a live connection and a recording alike.

Message time is the row's loop time in UTC by the daemon's anchor (telemetry header), as in MCAP.
"""

from __future__ import annotations

import json
from collections.abc import Sequence

import numpy as np

from daemon.net.telemetry_codec import FIELDS, TelemetryBatch
from daemon.recording import channels as C

_SKIP = len(FIELDS) - len(C.AXIS_FIELDS)


def _foxglove():
    try:
        import foxglove
    except ImportError as exc:
        raise RuntimeError("the Foxglove live view needs foxglove-sdk: pip install 'hydrotrack[viz]'") from exc
    return foxglove


class FoxgloveBridge:
    def __init__(self, axes: Sequence[str], host: str = "127.0.0.1", port: int = 8765,
                 name: str = "hydrotrack") -> None:
        fg = _foxglove()
        self.context = fg.Context()
        self.axes = tuple(axes)
        self.messages = C.AxisMessages()

        def schema(s: dict):
            return fg.Schema(name=s["title"], encoding="jsonschema", data=json.dumps(s).encode())

        self.axis_channels = {a: fg.Channel(C.axis_topic(a), schema=schema(C.AXIS_SAMPLE_SCHEMA),
                                            message_encoding="json", context=self.context) for a in self.axes}
        self.topic_channels = {t: fg.Channel(t, schema=schema(C.SCHEMAS[t]), message_encoding="json",
                                             context=self.context)
                               for t in (C.EVENTS_TOPIC, C.STATUS_TOPIC, C.FAULTS_TOPIC)}
        self.server = fg.start_server(name=name, host=host, port=port, context=self.context)
        self.port = self.server.port
        self.host = host
        self.rows = dict.fromkeys(self.axes, 0)
        self._faults = C.FaultsOnChange()
        self._utc0 = 0

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def on_batch(self, axis: str, b: TelemetryBatch) -> None:
        ch = self.axis_channels[axis]
        utc0 = b.loop_start_utc_ns
        self._utc0 = utc0 or self._utc0
        if not ch.has_sinks():  # no Foxglove client subscribed: encode nothing (the viz stays light)
            return
        t_s = b.t_s
        msgs = self.messages.encode_block(b.ticks, t_s, b.rows[:, _SKIP:].astype(np.float64), b.first_row)
        for t, m in zip(t_s.tolist(), msgs, strict=True):
            ch.log(m, log_time=utc0 + round(t * 1e9))
        self.rows[axis] += len(msgs)

    def _t_ns(self, msg: dict) -> int:
        t = msg.get("t_utc_ns")
        if isinstance(t, int):
            return t
        return self._utc0 + round(float(msg.get("t_s") or 0.0) * 1e9)

    def on_event(self, ev: dict) -> None:
        from daemon.net.messages import dumps

        self.topic_channels[C.EVENTS_TOPIC].log(dumps(ev), log_time=self._t_ns(ev))

    def on_status(self, st: dict) -> None:
        from daemon.net.messages import dumps

        t_ns = self._t_ns(st)
        self.topic_channels[C.STATUS_TOPIC].log(dumps(st), log_time=t_ns)
        faults = self._faults.message(float(st.get("t_s") or 0.0), st.get("faults") or [])
        if faults is not None:
            self.topic_channels[C.FAULTS_TOPIC].log(dumps(faults), log_time=t_ns)

    def close(self) -> None:
        self.server.stop()
