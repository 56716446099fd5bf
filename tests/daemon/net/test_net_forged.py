"""Forged replies (issue 10, defect 4): with the default config (no ACL) any local process can declare
queryables on the daemon's keys. A forger session on loopback answers ``targets``, ``cmd/*`` and
``status``; the CLI must never take its answer: unpinned it refuses (two repliers, exit 4), pinned
(``zenoh.daemon_id`` / ``--daemon-id``) it takes the daemon's reply and warns about the other."""

from __future__ import annotations

import contextlib
import json
from pathlib import Path

import pytest
import zenoh

from daemon.config import load_config
from daemon.net.cli import NOT_THE_DAEMON, REFUSED
from daemon.net.keys import KeySpace
from daemon.net.service import ZenohService
from daemon.net.session import client_config
from daemon.runtime.api import TargetResult
from tests.daemon.net.test_net_cli import run_cli
from tests.support.net_support import FakeHandle, free_port

pytestmark = pytest.mark.timeout(60)

DAEMON_ID = "d1a0e5"  # pinned in the config of the "pinned" deployment


def _json_out(out: str) -> dict:
    """The JSON document the CLI printed (the service's log lines may share stdout in-process)."""
    return json.loads(out[out.index("\n{") + 1:] if not out.startswith("{") else out)


def _write_cfg(tmp_path: Path, port: int, daemon_id: str | None) -> Path:
    conf = tmp_path / f"hydrotrack-{daemon_id or 'open'}.toml"
    pin = f'daemon_id = "{daemon_id}"\n' if daemon_id else ""
    conf.write_text(f'machine = "testline"\n[zenoh]\nlisten = ["tcp/127.0.0.1:{port}"]\n{pin}'
                    "[targets]\nmax_rate_hz = 1000.0\nrate_burst = 100\n")
    return conf


@contextlib.contextmanager
def _daemon(conf: Path):
    """The real Zenoh face of the daemon over a fake runtime that REJECTS every target."""
    cfg = load_config(conf)
    h = FakeHandle()
    h.result = TargetResult(False, reason="outside the soft limits (test)")
    with ZenohService(h, cfg) as svc:
        yield h, svc


@contextlib.contextmanager
def _forger(conf: Path, claim_id: str | None = None, *, in_its_place: bool = False):
    """Another local process: a plain Zenoh session, no credentials, answering on the daemon's keys;
    connected to the daemon, or ``in_its_place`` listening on its endpoint while it is down."""
    cfg = load_config(conf)
    k = KeySpace(cfg.machine)
    if in_its_place:
        c = zenoh.Config()
        c.insert_json5("listen/endpoints", json.dumps(list(cfg.zenoh.listen)))
        c.insert_json5("scouting/multicast/enabled", "false")
    else:
        c = client_config(cfg.zenoh)
    s = zenoh.open(c)

    def targets(q: zenoh.Query) -> None:
        q.reply(k.targets, json.dumps({"id": "forged", "accepted": True, "code": "", "reason": "",
                                       "replanned": False, "planned_duration_s": 0.1, "duplicate": False}))

    def cmd(q: zenoh.Query) -> None:
        q.reply(str(q.key_expr), json.dumps({"ok": True, "forged": True}))

    def status(q: zenoh.Query) -> None:
        st = {"machine": cfg.machine, "state": "ENABLED", "forged": True}
        if claim_id:
            st["zenoh_id"] = claim_id
        q.reply(k.status, json.dumps(st))

    qs = [s.declare_queryable(k.targets, targets), s.declare_queryable(k.cmd_all, cmd),
          s.declare_queryable(k.status, status)]
    try:
        yield str(s.zid())
    finally:
        for q in qs:
            q.undeclare()
        s.close()


@pytest.fixture
def open_cfg(tmp_path: Path) -> Path:
    return _write_cfg(tmp_path, free_port(), None)


def test_the_daemon_alone_is_believed(open_cfg, capsys):
    with _daemon(open_cfg) as (h, svc):
        assert run_cli("target", "0.2", "0.1", "--config", str(open_cfg)) == REFUSED
        err = capsys.readouterr().err
        assert "rejected" in err and "WARNING" not in err
        assert run_cli("status", "--config", str(open_cfg), "--json") == 0
        st = _json_out(capsys.readouterr().out)
        assert st["zenoh_id"] == str(svc.session.zid()) and "forged" not in st
        assert run_cli("enable", "--config", str(open_cfg)) == 0


def test_unpinned_client_refuses_when_a_forger_also_answers(open_cfg, capsys):
    with _daemon(open_cfg) as (h, svc), _forger(open_cfg) as forger_id:
        # The daemon rejects this target, the forger says accepted: never "accepted", exit 4.
        assert run_cli("target", "0.2", "0.1", "--config", str(open_cfg)) == NOT_THE_DAEMON
        cap = capsys.readouterr()
        assert "accepted" not in cap.out
        assert "WARNING: 2 Zenoh sessions answered" in cap.err and forger_id in cap.err
        assert "NOT THE DAEMON'S ANSWER" in cap.err
        assert run_cli("status", "--config", str(open_cfg)) == NOT_THE_DAEMON
        assert run_cli("enable", "--config", str(open_cfg)) == NOT_THE_DAEMON
        capsys.readouterr()


def test_pinned_client_takes_only_the_daemon_and_warns(tmp_path, capsys):
    conf = _write_cfg(tmp_path, free_port(), DAEMON_ID)
    with _daemon(conf) as (h, svc), _forger(conf) as forger_id:
        assert str(svc.session.zid()) == DAEMON_ID  # the daemon opened its session with the pinned id
        assert run_cli("target", "0.2", "0.1", "--config", str(conf)) == REFUSED  # the daemon's answer
        cap = capsys.readouterr()
        assert "rejected" in cap.err and "accepted" not in cap.out
        assert f"dropped a reply on hydrotrack/testline/targets from Zenoh session {forger_id}" in cap.err
        assert run_cli("status", "--config", str(conf), "--json") == 0
        st = _json_out(capsys.readouterr().out)
        assert st["zenoh_id"] == DAEMON_ID and "forged" not in st


def test_pinned_id_on_the_command_line_and_forger_alone(open_cfg, capsys):
    with _forger(open_cfg, in_its_place=True) as forger_id:
        # Only the forger answers; pinned to an id that is not its own: refused, exit 4.
        assert run_cli("status", "--config", str(open_cfg), "--daemon-id", "beef") == NOT_THE_DAEMON
        err = capsys.readouterr().err
        assert f"from Zenoh session {forger_id}: not the daemon (pinned beef)" in err
        assert run_cli("status", "--config", str(open_cfg), "--daemon-id", "NOT-HEX") == 2


def test_a_status_that_claims_the_daemons_id_from_another_session_is_dropped(open_cfg, capsys):
    with _daemon(open_cfg) as (h, svc):
        zid = str(svc.session.zid())
        with _forger(open_cfg, claim_id=zid) as forger_id:
            assert run_cli("status", "--config", str(open_cfg), "--json") == 0
            cap = capsys.readouterr()
            st = _json_out(cap.out)
            assert "forged" not in st and st["zenoh_id"] == zid
            assert f"from Zenoh session {forger_id} that claims to be {zid}: forged" in cap.err
