"""``hydrotrack viz``: the live view, a side process beside the daemon (never inside it).

``source`` subscribes to the daemon's Zenoh telemetry, events and status; ``foxglove_bridge``
serves them to Foxglove over the Foxglove SDK's WebSocket server; ``web`` serves the operator
page (``static/``) on 127.0.0.1. Both name their signals from ``daemon.recording.channels``.
"""
