"""A client of a running daemon over Zenoh: what the CLI (and tests, and a vision computer written
in Python) use. Client mode, connecting to the daemon's listen endpoints (``session.client_config``).

Whose answer is taken. Without an access-control config any process that reaches the Zenoh network
can declare queryables on the daemon's keys and answer in its place. So every query goes to every
queryable (``QueryTarget.ALL``) with no consolidation (``ConsolidationMode.NONE``: Zenoh would
otherwise keep one reply per key and drop the rest, possibly the daemon's), replies must be on the
queried key (``ReplyKeyExpr.MATCHING_QUERY``), and each reply's ``replier_id`` (the Zenoh id of the
session that sent it) is judged:

* with the daemon's id pinned (``zenoh.daemon_id`` in the config, which the daemon also opens its
  session with, or ``--daemon-id``): only its replies count; any other is dropped with a warning,
  and if only others answered, ``ForeignReply``;
* unpinned: one replier is taken as the daemon (nothing better is known); two or more is
  ``AmbiguousReply``, never a guess.

A status reply also carries the daemon's ``zenoh_id``; one that disagrees with its replier is dropped.
What this does not do: it cannot tell a forger from the daemon when the forger answers alone
(daemon down, id not pinned), and a pinned id does not stop a process that forges its Zenoh id too
(an id is configuration, not a secret). Subscriptions (events, telemetry, status stream) and the
liveliness token carry no checked identity at all. The real protection is authentication and the
ACL (``config/zenoh-acl.example.json5``): with it, only the daemon's user may reply on these keys.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import zenoh

from daemon.net.keys import KeySpace
from daemon.net.session import NetError, client_config, open_session


class NoReply(NetError):
    """Nobody answered: the daemon is not running, not reachable, or the ACL refused us."""


class ForeignReply(NetError):
    """Only Zenoh sessions other than the pinned daemon answered (a forger, or another daemon)."""


class AmbiguousReply(NetError):
    """More than one Zenoh session answered and no daemon id is pinned: no answer is taken."""


def replier_of(reply: zenoh.Reply) -> str | None:
    """The Zenoh id of the session that sent ``reply`` (``Reply.replier_id``, zenoh 1.x), or None."""
    rid = getattr(reply, "replier_id", None)
    return None if rid is None else str(rid.zid)


def _decode(r: zenoh.Reply) -> dict[str, Any]:
    if r.ok is not None:
        try:
            value = json.loads(r.ok.payload.to_bytes())
        except ValueError:
            return {"ok": False, "error": f"undecodable reply on {r.ok.key_expr}"}
        if not isinstance(value, dict):
            return {"ok": False, "error": f"reply on {r.ok.key_expr} is not an object"}
        return value
    err = r.err
    return {"ok": False, "error": err.payload.to_string() if err is not None else "an empty reply"}


def _warn_stderr(text: str) -> None:
    import sys

    print(f"WARNING: {text}", file=sys.stderr)


class DaemonClient:
    def __init__(self, cfg, connect: Sequence[str] | None = None, zenoh_config: str | Path | None = None,
                 timeout_s: float = 3.0, daemon_id: str | None = None,
                 warn: Callable[[str], None] = _warn_stderr) -> None:
        self.keys = KeySpace(cfg.machine)
        self.axes = tuple(cfg.axes)
        self.timeout_s = timeout_s
        #: the daemon's Zenoh id when pinned (only its replies count), else None
        self.daemon_id = daemon_id or cfg.zenoh.daemon_id
        #: the Zenoh id whose reply was taken last
        self.replier_id: str | None = None
        self.warn = warn
        self._zc = client_config(cfg.zenoh, connect, zenoh_config)
        self.endpoints = self._zc.get_json("connect/endpoints")
        self.session = open_session(self._zc, "client")

    def close(self) -> None:
        self.session.close()

    def __enter__(self) -> DaemonClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- queries ----------------------------------------------------------------------------------
    def replies(self, key: str, payload: bytes | None = None,
                timeout_s: float | None = None) -> list[tuple[str | None, dict[str, Any]]]:
        """Every reply to a query on ``key`` from every queryable, as (replier's Zenoh id, decoded
        JSON); an error reply becomes ``{"ok": false, ...}``. No identity check here (``_one``)."""
        return [(replier_of(r), _decode(r))
                for r in self.session.get(key, payload=payload, timeout=timeout_s or self.timeout_s,
                                          target=zenoh.QueryTarget.ALL,
                                          consolidation=zenoh.ConsolidationMode.NONE,
                                          accept_replies=zenoh.ReplyKeyExpr.MATCHING_QUERY)]

    def get_json(self, key: str, payload: bytes | None = None, timeout_s: float | None = None) -> list[dict[str, Any]]:
        """Every reply to a query on ``key``, decoded, whoever sent it."""
        return [value for _, value in self.replies(key, payload, timeout_s)]

    def _one(self, key: str, payload: bytes | None = None, timeout_s: float | None = None) -> dict[str, Any]:
        """The daemon's reply on ``key``: see the module docstring for whose reply that is."""
        got = self.replies(key, payload, timeout_s)
        if not got:
            raise NoReply(f"no reply on {key} within {timeout_s or self.timeout_s:g} s via {self.endpoints}: is the "
                          "daemon running, reachable, and does its access control let this identity ask?")
        kept = []
        for zid, value in got:
            claimed = value.get("zenoh_id")
            if claimed is not None and claimed != zid:
                self.warn(f"dropped a reply on {key} from Zenoh session {zid} that claims to be {claimed}: forged")
            elif self.daemon_id is not None and zid != self.daemon_id:
                self.warn(f"dropped a reply on {key} from Zenoh session {zid}: not the daemon "
                          f"(pinned {self.daemon_id}); another process answers on the daemon's keys")
            else:
                kept.append((zid, value))
        if not kept:
            raise ForeignReply(f"no reply on {key} from the daemon{f' {self.daemon_id}' if self.daemon_id else ''}: "
                               f"only other Zenoh sessions answered ({', '.join(sorted({str(z) for z, _ in got}))})")
        ids = sorted({str(z) for z, _ in kept})
        if len(ids) > 1:
            self.warn(f"{len(ids)} Zenoh sessions answered on {key}: {', '.join(ids)}. At most one is the daemon; "
                      "another process answers on its keys (without an access-control config any local process "
                      "can). Pin the daemon's id (--daemon-id, zenoh.daemon_id) or deploy the ACL.")
            raise AmbiguousReply(f"{len(ids)} Zenoh sessions answered on {key} ({', '.join(ids)}) and no daemon id is "
                                 "pinned: no answer taken")
        self.replier_id, value = kept[0]
        return value

    def alive(self, timeout_s: float = 1.0) -> bool:
        """Is the daemon's liveliness token present? A liveliness subscriber with history (a
        liveliness get right after connecting was seen to miss the token now and then)."""
        import threading

        seen = threading.Event()

        def on_token(sample: zenoh.Sample) -> None:
            if sample.kind == zenoh.SampleKind.PUT:
                seen.set()

        sub = self.session.liveliness().declare_subscriber(self.keys.alive, on_token, history=True)
        try:
            return seen.wait(timeout_s)
        finally:
            sub.undeclare()

    def status(self) -> dict[str, Any]:
        return self._one(self.keys.status)

    def command(self, name: str, args: Mapping[str, Any] | None = None) -> dict[str, Any]:
        return self._one(self.keys.cmd(name), json.dumps(dict(args)).encode() if args else None)

    def send_target(self, target: Mapping[str, Any], timeout_s: float | None = None) -> dict[str, Any]:
        """A target as a query: the daemon's answer (``accepted``, ``code``, ``reason``, ...)."""
        return self._one(self.keys.targets, json.dumps(dict(target)).encode(), timeout_s)

    def telemetry_schema(self) -> dict[str, Any]:
        return self._one(self.keys.telemetry_schema)

    # -- streams ----------------------------------------------------------------------------------
    def subscribe_json(self, key: str, callback: Callable[[dict[str, Any]], None]):
        def on_sample(sample: zenoh.Sample) -> None:
            try:
                callback(json.loads(sample.payload.to_bytes()))
            except ValueError:
                pass

        return self.session.declare_subscriber(key, on_sample)

    def subscribe_events(self, callback: Callable[[dict[str, Any]], None]):
        return self.subscribe_json(self.keys.events, callback)

    def subscribe_telemetry_bin(self, callback: Callable[[str, bytes], None]):
        """``callback(axis, batch_bytes)`` for every binary batch of every axis."""
        def on_sample(sample: zenoh.Sample) -> None:
            callback(str(sample.key_expr).rsplit("/", 1)[-1], sample.payload.to_bytes())

        return self.session.declare_subscriber(self.keys.telemetry_bin_all, on_sample)
