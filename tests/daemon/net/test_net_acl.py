"""The shipped access-control config (config/zenoh-acl.example.json5), on loopback with users in a
tmp file: only the vision computer's identity may send targets, only the HMI's may run commands,
everyone authenticated may read, and a session without valid credentials is refused."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest
import zenoh

from daemon.config import default_config_path, parse_config
from daemon.net.service import ZenohService
from daemon.net.session import client_config, daemon_listen_endpoints
from tests.support.net_support import FakeHandle, free_port, wait_until

pytestmark = pytest.mark.timeout(60)

EXAMPLE = default_config_path().parent / "zenoh-acl.example.json5"
USERS = {"vision": "v-secret", "hmi": "h-secret", "observer": "o-secret"}


@pytest.fixture
def acl_daemon(tmp_path: Path):
    users = tmp_path / "users.txt"
    users.write_text("".join(f"{u}:{p}\n" for u, p in USERS.items()))
    users.chmod(0o600)
    port = free_port()
    text = EXAMPLE.read_text()
    assert "LISTEN_ENDPOINT" in text and "/etc/hydrotrack/zenoh-users.txt" in text
    text = text.replace("LISTEN_ENDPOINT", f"tcp/127.0.0.1:{port}").replace("/etc/hydrotrack/zenoh-users.txt",
                                                                          str(users))
    conf = tmp_path / "zenoh-acl.json5"
    conf.write_text(text)
    cfg = parse_config({"machine": "line1", "zenoh": {"config_file": str(conf)}, "targets": {"max_rate_hz": 1000}})
    h = FakeHandle(machine="line1")
    with ZenohService(h, cfg) as svc:
        yield h, svc, cfg


def _session(cfg, user: str | None, password: str | None = None) -> zenoh.Session:
    c = client_config(cfg.zenoh)
    if user is not None:
        c.insert_json5("transport/auth/usrpwd", json.dumps({"user": user, "password": password or USERS[user]}))
    return zenoh.open(c)


def _replies(s: zenoh.Session, key: str, payload: bytes | None = None) -> list[dict]:
    return [json.loads(r.ok.payload.to_bytes()) for r in s.get(key, payload=payload, timeout=1.5) if r.ok is not None]


def test_client_finds_the_daemon_endpoint_in_its_config_file(acl_daemon):
    h, svc, cfg = acl_daemon
    assert daemon_listen_endpoints(cfg.zenoh)[0].startswith("tcp/127.0.0.1:")


def test_only_vision_puts_targets(acl_daemon):
    h, svc, cfg = acl_daemon
    hmi, observer, vision = _session(cfg, "hmi"), _session(cfg, "observer"), _session(cfg, "vision")
    try:
        time.sleep(0.3)
        hmi.put(svc.keys.targets, b'{"id": "from-hmi", "x_m": 0.1}')
        observer.put(svc.keys.targets, b'{"id": "from-observer", "x_m": 0.1}')
        assert _replies(hmi, svc.keys.targets, b'{"id": "q-hmi", "x_m": 0.1}') == []
        # sent after the refused ones on the same loopback path: once it has arrived, they would have too
        vision.put(svc.keys.targets, b'{"id": "from-vision", "x_m": 0.1}')
        assert wait_until(lambda: [r.target_id for r in h.requests()] == ["from-vision"], 5.0)
        answer = _replies(vision, svc.keys.targets, b'{"id": "q-vision", "x_m": 0.1}')
        assert len(answer) == 1 and answer[0]["accepted"]
        time.sleep(0.2)
        assert [r.target_id for r in h.requests()] == ["from-vision", "q-vision"]
        assert svc.intake.counters.received == 2  # the refused messages never reached the subscriber
    finally:
        for s in (hmi, observer, vision):
            s.close()


def test_only_hmi_runs_commands(acl_daemon):
    h, svc, cfg = acl_daemon
    hmi, vision, observer = _session(cfg, "hmi"), _session(cfg, "vision"), _session(cfg, "observer")
    try:
        time.sleep(0.3)
        assert _replies(vision, svc.keys.cmd("enable")) == []
        assert _replies(observer, svc.keys.cmd("disable")) == []
        assert h.commands == []
        ok = _replies(hmi, svc.keys.cmd("enable"), b'{"axis": "x"}')
        assert ok and ok[0]["ok"]
        assert h.commands == [("enable", {"axis": "x"})]
    finally:
        for s in (hmi, vision, observer):
            s.close()


def test_everyone_authenticated_reads_status_and_events(acl_daemon):
    h, svc, cfg = acl_daemon
    observer = _session(cfg, "observer")
    try:
        events: list = []
        sub = observer.declare_subscriber(svc.keys.events, lambda s: events.append(json.loads(s.payload.to_bytes())))
        time.sleep(0.3)
        st = _replies(observer, svc.keys.status)
        assert st and st[0]["machine"] == "line1"
        h.emit("state", axis="x", state="ENABLED")
        assert wait_until(lambda: any(e["kind"] == "state" for e in events))
        sub.undeclare()
        alive: list = []
        lsub = observer.liveliness().declare_subscriber(svc.keys.alive, lambda s: alive.append(s.kind), history=True)
        assert wait_until(lambda: zenoh.SampleKind.PUT in alive)
        lsub.undeclare()
    finally:
        observer.close()


def test_nobody_can_inject_events(acl_daemon):
    """A fake in_position on the events key (it would fire the blade) never reaches a subscriber."""
    h, svc, cfg = acl_daemon
    vision, hmi, observer = _session(cfg, "vision"), _session(cfg, "hmi"), _session(cfg, "observer")
    try:
        events: list = []
        sub = observer.declare_subscriber(svc.keys.events, lambda s: events.append(json.loads(s.payload.to_bytes())))
        time.sleep(0.3)
        fake = json.dumps({"seq": 1, "kind": "in_position", "target_id": "x", "source": "runtime", "data": {}})
        vision.put(svc.keys.events, fake)
        hmi.put(svc.keys.events, fake)
        h.emit("in_position", "real", time_to_in_position_s=0.2)  # published by the daemon after the fakes
        assert wait_until(lambda: any(e.get("target_id") == "real" for e in events))
        time.sleep(0.2)
        assert [e["target_id"] for e in events] == ["real"]
        sub.undeclare()
    finally:
        for s in (vision, hmi, observer):
            s.close()


@pytest.mark.parametrize("user, password", [(None, None), ("vision", "wrong"), ("mallory", "x")])
def test_session_without_valid_credentials_is_refused(acl_daemon, user, password):
    h, svc, cfg = acl_daemon
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        _session(cfg, user, password)
