"""The Zenoh key space of one machine: every key expression the daemon and its clients use.

Everything lives under ``hydrotrack/<machine>/``; docs/zenoh.md documents each
key with its payload schema. Only this module spells key strings, so a rename is one edit.

===============================  =========================  ======================================
key                              how                        payload
===============================  =========================  ======================================
``targets``                      put / query (reply)        target JSON in; reply: answer JSON
``events``                       put by the daemon          one event JSON per put
``status``                       put ~10 Hz / query         status JSON
``alive``                        liveliness token           (none)
``telemetry/bin/<axis>``         put every few ms           binary batch (``telemetry_codec``)
``telemetry/json``               put ~50 Hz                 decimated JSON, all axes
``telemetry/schema``             query                      layout of the binary batches (JSON)
``cmd/<name>``                   query (reply)              optional JSON object of arguments
===============================  =========================  ======================================
"""

from __future__ import annotations

from dataclasses import dataclass

ROOT = "hydrotrack"

#: Commands answered on ``cmd/<name>``: the runtime's ``command()`` names a remote may call.
COMMANDS = ("enable", "disable", "reset", "controller", "gains", "config")

_FORBIDDEN = set("/*$?#")


def check_chunk(name: str, what: str) -> str:
    """A single key chunk (machine or axis name): non-empty, no '/', no wildcard or selector syntax."""
    if not name or any(c in _FORBIDDEN for c in name) or name.strip() != name:
        raise ValueError(f"{what} {name!r} cannot be used in a Zenoh key: it must be a non-empty word "
                         "without '/', '*', '$', '?', '#' or surrounding spaces")
    return name


@dataclass(frozen=True, slots=True)
class KeySpace:
    machine: str

    def __post_init__(self) -> None:
        check_chunk(self.machine, "machine name")

    @property
    def prefix(self) -> str:
        return f"{ROOT}/{self.machine}"

    @property
    def targets(self) -> str:
        return f"{self.prefix}/targets"

    @property
    def events(self) -> str:
        return f"{self.prefix}/events"

    @property
    def status(self) -> str:
        return f"{self.prefix}/status"

    @property
    def alive(self) -> str:
        return f"{self.prefix}/alive"

    @property
    def telemetry_json(self) -> str:
        return f"{self.prefix}/telemetry/json"

    @property
    def telemetry_schema(self) -> str:
        return f"{self.prefix}/telemetry/schema"

    @property
    def telemetry_bin_all(self) -> str:
        return f"{self.prefix}/telemetry/bin/*"

    def telemetry_bin(self, axis: str) -> str:
        return f"{self.prefix}/telemetry/bin/{check_chunk(axis, 'axis name')}"

    @property
    def cmd_all(self) -> str:
        return f"{self.prefix}/cmd/*"

    def cmd(self, name: str) -> str:
        return f"{self.prefix}/cmd/{check_chunk(name, 'command name')}"

    def command_of(self, key: str) -> str | None:
        """The command name of a concrete ``cmd/<name>`` key, None for anything else (wildcards too)."""
        head = f"{self.prefix}/cmd/"
        if not key.startswith(head):
            return None
        name = key[len(head):]
        if not name or any(c in _FORBIDDEN for c in name):
            return None
        return name
