"""Zenoh session configs built from ``[zenoh]``: the daemon's, and a client's that reaches it.

The daemon: ``config_file`` (a full JSON5 Zenoh config: TLS, user/password, access control) when
set, else mode, listen and connect endpoints and multicast scouting from the fields; the default
is a peer listening on tcp/127.0.0.1:7447 only, with multicast scouting off, so nothing leaves the
machine unless the config says so.

A client (the CLI, tests): client mode, connecting to the daemon's listen endpoints (a wildcard
address such as 0.0.0.0 becomes loopback), multicast scouting off; ``client_config_file`` (or an
explicit file) supplies credentials for an ACL deployment.

Open sessions after any fork, never before (docs/architecture.md, "Forks and Zenoh sessions").
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import zenoh

from daemon.net.config import ZenohConfig

if TYPE_CHECKING:
    from daemon.config import DaemonConfig


class NetError(Exception):
    """A Zenoh session could not be opened or used; the message says which endpoint and why."""


def _insert(c: zenoh.Config, key: str, value) -> None:
    c.insert_json5(key, json.dumps(value))


def daemon_config(zc: ZenohConfig) -> zenoh.Config:
    """The daemon's session. Timestamping is always on, a config file or not: Zenoh's HLC then
    stamps every target put on receipt, before it waits in a ring, which is the order the intake
    keeps (``daemon.net.service``, "Order")."""
    if zc.config_file:
        c = _from_file(zc.config_file)
    else:
        c = zenoh.Config()
        _insert(c, "mode", zc.mode)
        _insert(c, "listen/endpoints", list(zc.listen))
        _insert(c, "connect/endpoints", list(zc.connect))
        _insert(c, "scouting/multicast/enabled", zc.multicast_scouting)
    _insert(c, "timestamping/enabled", True)
    if zc.daemon_id:  # the id clients pin (daemon/net/client.py): the session takes it as its own
        _insert(c, "id", zc.daemon_id)
    return c


def _from_file(path: str | Path) -> zenoh.Config:
    p = Path(path)
    if not p.is_file():
        raise NetError(f"Zenoh config file {p} does not exist")
    try:
        return zenoh.Config.from_file(str(p))
    except Exception as exc:  # noqa: BLE001 - zenoh.ZError, or the JSON5 parser's own error type
        raise NetError(f"Zenoh config file {p} is invalid: {exc}") from None


def _endpoints_from_json(raw: str | None, mode: str) -> list[str]:
    if not raw or raw == "null":
        return []
    val = json.loads(raw)
    if isinstance(val, dict):  # per-mode form: {"router": [...], "peer": [...]}
        val = val.get(mode, [])
    return [str(e) for e in val] if isinstance(val, list) else []


def daemon_listen_endpoints(zc: ZenohConfig) -> list[str]:
    """Where the daemon listens, from its fields or its config file."""
    if not zc.config_file:
        return list(zc.listen)
    c = _from_file(zc.config_file)
    mode = json.loads(c.get_json("mode") or '"peer"') or "peer"
    return _endpoints_from_json(c.get_json("listen/endpoints"), mode)


def reachable(endpoint: str) -> str:
    """A listen endpoint as a client would dial it: wildcard addresses become loopback."""
    proto, sep, rest = endpoint.partition("/")
    if not sep:
        return endpoint
    addr, hsep, meta = rest.partition("#")
    for wildcard, loop in (("0.0.0.0:", "127.0.0.1:"), ("[::]:", "[::1]:")):
        if addr.startswith(wildcard):
            addr = loop + addr[len(wildcard):]
    return f"{proto}/{addr}{hsep}{meta}"


def client_config(zc: ZenohConfig, connect: Sequence[str] | None = None,
                  config_file: str | Path | None = None) -> zenoh.Config:
    """A client session config that reaches the daemon described by ``zc``."""
    file = config_file or zc.client_config_file
    c = _from_file(file) if file else zenoh.Config()
    endpoints = list(connect) if connect else []
    if not endpoints and file:
        endpoints = _endpoints_from_json(c.get_json("connect/endpoints"), "client")
    if not endpoints:
        endpoints = [reachable(e) for e in daemon_listen_endpoints(zc)]
    if not endpoints:
        raise NetError("no endpoint to reach the daemon: its config listens nowhere; pass --connect")
    _insert(c, "mode", "client")
    _insert(c, "connect/endpoints", endpoints)
    _insert(c, "listen/endpoints", [])
    _insert(c, "scouting/multicast/enabled", False)
    return c


def open_session(c: zenoh.Config, what: str) -> zenoh.Session:
    try:
        return zenoh.open(c)
    except Exception as exc:  # noqa: BLE001 - zenoh raises ZError and, for config problems, others
        endpoints = c.get_json("connect/endpoints"), c.get_json("listen/endpoints")
        raise NetError(f"cannot open the {what} Zenoh session (connect {endpoints[0]}, listen {endpoints[1]}): "
                       f"{_short(exc)}") from None


def _short(exc: Exception) -> str:
    """Zenoh errors end with ' at /path/to/file.rs:line.': keep the sentence."""
    text = str(exc)
    cut = text.find(" at /")
    return (text[:cut] if cut > 0 else text).strip()


def validate_zenoh(cfg: DaemonConfig) -> list[tuple[str, str]]:
    """The daemon's Zenoh session config as start-up builds it (``config_file`` readable, valid
    JSON5), without opening a session."""
    if not cfg.zenoh.enabled:
        return []
    def one_line(err: Exception) -> str:  # zenoh's parser errors span lines and end " at /src/file.rs:N"
        text = str(err)
        cut = text.find(" at /")
        return " ".join((text[:cut] if cut > 0 else text).split())

    try:
        daemon_config(cfg.zenoh)
    except NetError as err:
        return [("zenoh.config_file" if cfg.zenoh.config_file else "zenoh", one_line(err))]
    except Exception as err:  # noqa: BLE001 - zenoh's own errors (ZError and others)
        return [("zenoh", one_line(err))]
    return []
