"""ZenohService over real Zenoh sessions on 127.0.0.1 (test-chosen free ports, multicast scouting
off, time-outs, always closed), against a fake RuntimeHandle: targets by put and by query, every
kind of bad payload refused before submit_target, commands, status, events, liveliness, floods,
and a clean close."""

from __future__ import annotations

import json
import threading
import time

import pytest
import zenoh

from daemon.net.service import ZenohService
from daemon.runtime.api import TargetResult
from tests.daemon.runtime.test_net_targets import BAD
from tests.support.net_support import FakeHandle, client, get_json, make_cfg, wait_until

pytestmark = pytest.mark.timeout(60)

FAST = {"max_rate_hz": 1000.0, "rate_burst": 1000}


@pytest.fixture
def rig():
    """A running service with a fake handle, a client session, and the events the client sees."""
    h = FakeHandle()
    cfg = make_cfg(targets={**FAST, "max_payload_bytes": 512})
    events: list[dict] = []
    with ZenohService(h, cfg) as svc, client(cfg) as c:
        sub = c.declare_subscriber(svc.keys.events, lambda s: events.append(json.loads(s.payload.to_bytes())))
        time.sleep(0.3)  # declarations propagate
        yield h, svc, c, events
        sub.undeclare()


def _payload(p) -> bytes:
    return p if isinstance(p, bytes) else json.dumps(p).encode()


def test_good_target_by_put_reaches_submit_target(rig):
    h, svc, c, events = rig
    c.put(svc.keys.targets, b'{"id": "fish-1", "x_m": 0.12, "y_m": 0.2}')
    assert wait_until(lambda: len(h.requests()) == 1)
    r = h.requests()[0]
    assert r.target_id == "fish-1" and dict(r.positions_m) == {"x": 0.12, "y": 0.2}
    assert wait_until(lambda: any(e["kind"] == "accepted" for e in events))
    ev = next(e for e in events if e["kind"] == "accepted")
    assert ev["target_id"] == "fish-1" and ev["source"] == "runtime"


def test_target_query_is_answered_accepted_or_rejected(rig):
    h, svc, c, events = rig
    ok = get_json(c, svc.keys.targets, b'{"id": "q1", "x_m": 0.1}')
    assert ok == [{"id": "q1", "accepted": True, "code": "", "reason": "", "replanned": False,
                   "planned_duration_s": 0.25, "duplicate": False}]
    h.result = TargetResult(False, reason="machine is disabled")
    no = get_json(c, svc.keys.targets, b'{"id": "q2", "x_m": 0.1}')[0]
    assert not no["accepted"] and no["code"] == "runtime" and no["reason"] == "machine is disabled"
    assert [r.target_id for r in h.requests()] == ["q1", "q2"]


def test_every_bad_payload_is_refused_over_zenoh_and_never_submitted(rig):
    h, svc, c, events = rig
    for i, (payload, code, words) in enumerate(BAD):
        data = _payload(payload)
        if code not in ("oversize", "encoding", "json"):  # give each its own id so none is a duplicate
            try:
                obj = json.loads(data)
            except ValueError:
                obj = None
            if isinstance(obj, dict) and isinstance(obj.get("id"), str) and obj["id"] == "a":
                data = data.replace(b'"a"', f'"bad{i}"'.encode(), 1)
        if code == "oversize":
            data = b"x" * 600
        replies = get_json(c, svc.keys.targets, data)
        assert len(replies) == 1, (payload, replies)
        ans = replies[0]
        assert not ans["accepted"] and ans["code"] == code, (payload, ans)
        for w in words:
            if code != "oversize":
                assert w in ans["reason"], (w, ans)
    # the same payloads as puts: answered on the events key, never submitted
    time.sleep(1.1)  # network rejection events are rate-limited (20/s): let the bucket refill
    n_events = len(events)
    for payload, code, _words in BAD[:12]:
        c.put(svc.keys.targets, _payload(payload) if code != "oversize" else b"x" * 600)
    assert wait_until(lambda: len([e for e in events[n_events:] if e["kind"] == "rejected"]) >= 12)
    rej = [e for e in events[n_events:] if e["kind"] == "rejected"]
    assert all(e["source"] == "net" and e["data"]["via"] == "put" and e["data"]["reason"] for e in rej)
    assert h.requests() == []
    assert svc.intake.counters.submitted == 0


def test_duplicate_id_answered_with_the_earlier_reply_not_rerun(rig):
    h, svc, c, events = rig
    first = get_json(c, svc.keys.targets, b'{"id": "dup", "x_m": 0.1}')[0]
    c.put(svc.keys.targets, b'{"id": "dup", "x_m": 0.2}')
    again = get_json(c, svc.keys.targets, b'{"id": "dup", "x_m": 0.15}')[0]
    assert first["accepted"] and not first["duplicate"]
    assert again["accepted"] and again["duplicate"] and again["planned_duration_s"] == first["planned_duration_s"]
    assert wait_until(lambda: any(e["source"] == "net" and e["data"].get("duplicate") for e in events))
    assert [r.target_id for r in h.requests()] == ["dup"]


def test_targets_only_on_their_exact_key(rig):
    """A wildcard query that matches the targets key (someone browsing hydrotrack/**) carries no
    target, and a DELETE on it is not a target either: nothing is submitted."""
    h, svc, c, events = rig
    list(c.get(f"{svc.keys.prefix}/**", payload=b'{"id": "w", "x_m": 0.1}', timeout=1.0))
    list(c.get(f"{svc.keys.prefix}/*", payload=b'{"id": "w2", "x_m": 0.1}', timeout=1.0))
    c.delete(svc.keys.targets)
    c.put(f"{svc.keys.prefix}/*", b'{"id": "wput", "x_m": 0.1}')  # zenoh allows a put on a wildcard
    empty = get_json(c, svc.keys.targets)
    assert len(empty) == 1 and empty[0]["code"] == "schema" and "must carry the target JSON" in empty[0]["reason"]
    c.put(svc.keys.targets, b'{"id": "real", "x_m": 0.1}')  # the path is live: this one arrives
    assert wait_until(lambda: len(h.requests()) == 1)
    time.sleep(0.1)
    assert [r.target_id for r in h.requests()] == ["real"]
    assert svc.ignored["wildcard"] >= 3 and svc.ignored["delete"] == 1
    assert wait_until(lambda: any("must be put on exactly" in (e.get("data") or {}).get("reason", "") for e in events))


def test_commands_over_queryables(rig):
    h, svc, c, events = rig
    assert get_json(c, svc.keys.cmd("enable"))[0]["ok"]
    assert get_json(c, svc.keys.cmd("disable"), b'{"axis": "y"}')[0]["ok"]
    assert get_json(c, svc.keys.cmd("reset") + "?axis=x")[0]["ok"]
    assert get_json(c, svc.keys.cmd("controller"), b'{"kind": "pd"}')[0]["ok"]
    gains = get_json(c, svc.keys.cmd("gains"))[0]
    assert gains["ok"] and gains["gains"]["x"]["k1_mA_per_m"] == 2.0e4
    assert get_json(c, svc.keys.cmd("config"))[0]["ok"]
    assert h.commands == [("enable", None), ("disable", {"axis": "y"}), ("reset", {"axis": "x"}),
                          ("controller", {"kind": "pd"}), ("gains", None), ("config", None)]


@pytest.mark.parametrize("key, payload, words", [
    ("controller", b'{"kind": "pid"}', "kind must be one of pd, afc"),
    ("controller", None, "kind must be one of"),
    ("enable", b'{"axis": "z"}', "axis 'z' is not a configured axis"),
    ("enable", b'{"axes": "x"}', "unknown argument 'axes'"),
    ("gains", b'{"axis": "x"}', "unknown argument 'axis' (accepted: none)"),
    ("enable", b'[1]', "must be a JSON object"),
    ("enable", b'{bad', "not a valid UTF-8 JSON object"),
    ("launch", None, "unknown command 'launch'"),
])
def test_bad_commands_are_refused_with_a_reason_and_never_run(rig, key, payload, words):
    h, svc, c, events = rig
    reply = get_json(c, svc.keys.cmd(key), payload)
    assert len(reply) == 1 and reply[0]["ok"] is False and words in reply[0]["error"], reply
    assert h.commands == []


def test_wildcard_command_query_runs_nothing(rig):
    h, svc, c, events = rig
    assert get_json(c, f"{svc.keys.prefix}/cmd/*", timeout_s=1.0) == []
    assert get_json(c, f"{svc.keys.prefix}/cmd/**", timeout_s=1.0) == []
    assert h.commands == []


def test_runtime_command_errors_become_replies(rig):
    h, svc, c, events = rig

    def broken(name, args=None):
        raise RuntimeError("tick not running")

    h.command = broken
    reply = get_json(c, svc.keys.cmd("enable"))[0]
    assert reply["ok"] is False and "tick not running" in reply["error"]


def test_status_published_about_10hz_and_answered_on_query(rig):
    h, svc, c, events = rig
    got: list[dict] = []
    sub = c.declare_subscriber(svc.keys.status, lambda s: got.append(json.loads(s.payload.to_bytes())))
    time.sleep(1.05)
    sub.undeclare()
    assert 7 <= len(got) <= 13, len(got)
    assert got[-1]["machine"] == "testline" and got[-1]["state"] == "ENABLED"
    assert [g["seq"] for g in got] == list(range(got[0]["seq"], got[0]["seq"] + len(got)))
    assert "targets" in got[-1]["net"] and "zenoh-targets-put" in got[-1]["net"]["workers"]
    q = get_json(c, svc.keys.status)
    assert len(q) == 1 and q[0]["axes"]["x"]["state"] == "ENABLED"


def test_liveliness_token_comes_and_goes():
    h = FakeHandle()
    cfg = make_cfg()
    svc = ZenohService(h, cfg).start()
    try:
        with client(cfg) as c:
            seen: list = []
            sub = c.liveliness().declare_subscriber(svc.keys.alive, lambda s: seen.append(s.kind), history=True)
            assert wait_until(lambda: zenoh.SampleKind.PUT in seen)
            # a liveliness get right after connecting misses the token now and then (zenoh 1.10):
            # the subscriber with history above is the reliable way; the get is checked with retries
            replies = []
            for _ in range(5):
                replies = list(c.liveliness().get(svc.keys.alive, timeout=1.0))
                if replies:
                    break
                time.sleep(0.2)
            assert len(replies) == 1 and str(replies[0].ok.key_expr) == svc.keys.alive
            svc.close()
            assert wait_until(lambda: zenoh.SampleKind.DELETE in seen, 5.0)
            sub.undeclare()
    finally:
        svc.close()


def test_runtime_events_are_forwarded_in_order_with_seq(rig):
    h, svc, c, events = rig
    for i in range(50):
        h.emit("state", axis="x", state=f"S{i}")
    h.emit("in_position", target_id="t9", time_to_in_position_s=0.31, axes={"x": {"final_error_m": 1e-5}})
    h.emit("fault", axis="y", code="FOLLOWING", message="following error 6 mm", value=float("nan"))
    assert wait_until(lambda: len(events) >= 52)
    states = [e["data"]["state"] for e in events if e["kind"] == "state"]
    assert states == [f"S{i}" for i in range(50)]
    seqs = [e["seq"] for e in events]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    ip = next(e for e in events if e["kind"] == "in_position")
    assert ip["target_id"] == "t9" and ip["data"]["axes"]["x"]["final_error_m"] == 1e-5
    fault = next(e for e in events if e["kind"] == "fault")
    assert fault["axis"] == "y" and fault["data"]["value"] is None  # NaN is not JSON: null


def test_event_listener_never_blocks_and_drops_when_full():
    """The runtime's event thread must never wait for the network: a full queue drops and counts."""
    h = FakeHandle()
    cfg = make_cfg(zenoh_cfg={"event_queue_size": 16})
    svc = ZenohService(h, cfg)
    svc.session = object()  # not started: nothing drains the queue
    h.add_event_listener(svc._on_event)
    t0 = time.perf_counter()
    for i in range(1000):
        h.emit("state", axis="x", n=i)
    assert time.perf_counter() - t0 < 0.5
    assert svc.events_dropped == 1000 - 16


def test_flood_of_bad_targets_is_bounded_and_never_submitted():
    """20k bad targets as fast as a client can put them: the worker hands at most its budget to
    Python (the rest is dropped inside Zenoh), nothing reaches submit_target, the rejection
    events are rate-limited, and a good target and a status query still get through after."""
    h = FakeHandle()
    cfg = make_cfg(zenoh_cfg={"ingress_budget_per_s": 500})
    events: list[dict] = []
    with ZenohService(h, cfg) as svc, client(cfg) as c:
        sub = c.declare_subscriber(svc.keys.events, lambda s: events.append(json.loads(s.payload.to_bytes())))
        pub = c.declare_publisher(svc.keys.targets, congestion_control=zenoh.CongestionControl.DROP)
        time.sleep(0.3)
        t0 = time.monotonic()
        for i in range(20000):
            pub.put(b'{"id": "f%d", "x_m": NaN}' % i)
        time.sleep(0.5)
        elapsed = time.monotonic() - t0
        w = next(w for w in svc._workers if w.name == "zenoh-targets-put")
        assert w.items <= 500 * elapsed + 50, (w.items, elapsed)
        assert w.throttled_s > 0
        assert h.requests() == []
        rejected = [e for e in events if e["kind"] == "rejected"]
        assert len(rejected) <= 20 * elapsed + 25  # 20/s after a burst of 20
        time.sleep(1.0)  # the ring channel drains (at most 32 left); then the good one passes
        c.put(svc.keys.targets, b'{"id": "good", "x_m": 0.1}')
        assert wait_until(lambda: [r.target_id for r in h.requests()] == ["good"], 5.0)
        assert get_json(c, svc.keys.status)[0]["machine"] == "testline"
        assert any("suppressed" in e["data"] for e in events if e["source"] == "net") or len(rejected) < 20
        sub.undeclare()


def test_close_stops_every_thread_and_is_idempotent():
    h = FakeHandle()
    cfg = make_cfg()
    before = set(threading.enumerate())
    svc = ZenohService(h, cfg).start()
    names = {w.name for w in svc._workers}
    assert {"zenoh-targets-put", "zenoh-targets-get", "zenoh-cmd", "zenoh-events", "zenoh-status",
            "zenoh-telemetry"} <= names
    svc.close()
    svc.close()
    assert all(not w.is_alive() for w in svc._workers)
    assert not [t for t in threading.enumerate() if t not in before and t.name.startswith("zenoh-")]
    h.emit("state", axis="x")  # the listener stays registered (no remove in the contract) and is quiet
    assert svc._events.qsize() == 0
    # the port is free again: a new service can listen on it
    with ZenohService(FakeHandle(), cfg):
        pass


def test_listen_port_in_use_is_a_clear_error():
    cfg = make_cfg()
    with ZenohService(FakeHandle(), cfg):
        from daemon.net.session import NetError

        with pytest.raises(NetError, match="cannot open the daemon Zenoh session"):
            ZenohService(FakeHandle(), cfg).start()


def test_a_good_target_inside_a_flood_of_bad_ones_is_accepted_and_every_message_counted():
    """Issue 13: the vision computer's targets must get through a 10 000/s flood of bad ones on the
    same key. At the old ingress budget (200/s, ring of 32) the worker turned 2 % of the flood over
    and the good target was dropped with the rest; at the default budget the worker turns over every
    message, so each bad one is refused and counted and the good one reaches submit_target.
    At SCHED_FIFO 1 (``priority``, the companion's ``zenoh.worker_priority`` option): at SCHED_OTHER,
    on a loaded machine, the worker falls behind for longer than its ring holds and drops messages
    (2336 of 3001 once), which is a figure of the machine, not of the service."""
    h = FakeHandle()
    cfg = make_cfg()  # the default budget
    n_bad, rate_hz = 3000, 10_000.0
    with ZenohService(h, cfg, priority=1) as svc, client(cfg) as c:
        pub = c.declare_publisher(svc.keys.targets)
        time.sleep(0.3)
        t0 = time.monotonic()
        for i in range(n_bad):
            if i == n_bad // 2:
                pub.put(b'{"id": "good", "x_m": 0.1, "y_m": 0.12}')
            pub.put(b'{"id": "f%d", "x_m": NaN}' % i if i % 2 else b'{"id": "f%d", "z_m": 0.1}' % i)
            if i % 10 == 9:  # paced like the flood: 10 per ms
                time.sleep(max(0.0, t0 + (i + 1) / rate_hz - time.monotonic()))
        counters = svc.intake.counters
        assert wait_until(lambda: counters.received == n_bad + 1, 5.0), counters.as_dict()
        assert [r.target_id for r in h.requests()] == ["good"]
        assert counters.submitted == counters.accepted == 1
        assert counters.rejected["non_finite"] == n_bad // 2 and counters.rejected["schema"] == n_bad // 2
        w = next(w for w in svc._workers if w.name == "zenoh-targets-put")
        assert w.items == n_bad + 1
