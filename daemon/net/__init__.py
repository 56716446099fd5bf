"""The daemon's network face over Zenoh: targets in, events, telemetry and status out, commands.

Modules, one job each: ``config`` (the ``[zenoh]`` and ``[targets]`` sections), ``keys`` (the key
space), ``targets`` (payload parsing and validation, pure), ``commands`` (command arguments,
pure), ``messages`` (JSON shapes), ``telemetry_codec`` (the binary layout), ``telemetry_pub``
(the telemetry publisher), ``workers`` (the network threads), ``session`` (Zenoh configs),
``service`` (``ZenohService``), ``client`` (``DaemonClient``), ``cli`` (the commands that talk
to a running daemon). docs/zenoh.md documents the keys and payloads.
"""
