"""Zenoh end to end: a client (as the vision computer and an HMI would be) against ``hydrotrack
run`` with the real-time emulator process, all on 127.0.0.1 with test-chosen ports."""

from __future__ import annotations

import threading
import time

import pytest

from daemon.config import default_config_path, load_config
from daemon.demo.run import free_tcp_port
from daemon.net.client import DaemonClient
from daemon.net.telemetry_codec import GapTracker, decode_batch
from daemon.runtime.process import daemon_process
from plant_emulator.process import emulator_process
from tests.support.hil import TOLERANT_STALE

pytestmark = pytest.mark.timeout(180)


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("netd")
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    with emulator_process(["x", "y"], seed=4, lockstep=False, watchdog_ms=100.0) as emu:  # not under test here
        sets = ["--set", "hal.backend=emulator", "--set", f"hal.options.port={emu.port}",
                "--set", f'zenoh.listen=["{ep}"]', *TOLERANT_STALE]
        with daemon_process(default_config_path(), tmp / "ctl.sock", extra=sets) as d:
            with DaemonClient(load_config(), connect=[ep], timeout_s=3.0) as c:
                assert c.alive(10.0)
                events: list[dict] = []
                sub = c.subscribe_events(events.append)
                yield d, c, events
                sub.undeclare()


def wait_for(pred, timeout_s=5.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        got = pred()
        if got:
            return got
        time.sleep(0.01)
    return None


def test_targets_over_zenoh_move_both_axes_to_in_position(rig):
    d, c, events = rig
    assert c.command("enable")["ok"]
    reply = c.send_target({"id": "z1", "x_m": 0.16, "y_m": 0.14})
    assert reply["accepted"], reply
    ev = wait_for(lambda: [e for e in events if e["kind"] == "in_position" and e["target_id"] == "z1"])
    assert ev, events[-5:]
    axes = ev[0]["data"]["axes"]
    assert set(axes) == {"x", "y"} and all(abs(a["final_error_m"]) <= 5e-4 for a in axes.values())
    acc = [e for e in events if e["kind"] == "accepted" and e["target_id"] == "z1"]
    assert acc and acc[0]["data"]["t_apply_mono_s"] > 0
    st = c.status()
    assert abs(st["axes"]["x"]["position_m"] - 0.16) < 5e-4 and st["faults"] == []


BAD = [
    (b'{"id": "b1", "x_m": NaN}', "non_finite"),  # NaN: not JSON, and not a position
    (b'{"id": "b2", "x_m": 1e400}', None),         # inf after parsing
    (b'{"id": "b3", "x_m": "0.1"}', "type"),
    (b'{"id": "b4", "x_m": true}', "type"),
    (b'{"x_m": 0.1}', "schema"),                   # no id
    (b'{"id": "b6", "z_m": 0.1}', "schema"),       # unknown axis
    (b'{"id": "b7", "x_m": 0.1, "colour": 3}', "schema"),
    (b'{"id": "b8", "x_m": 0.295}', "limits"),     # beyond the soft limit less the margin
    (b'{"id": "b9", "x_m": 0.0}', "limits"),
    (b'\xff\xfe', "encoding"),
    (b'{"id": "b11", "x_m": 0.1' + b' ' * 2000 + b'}', "oversize"),
]


def test_bad_targets_are_rejected_with_a_reason_and_the_axes_stay_put(rig):
    d, c, events = rig
    assert c.command("enable")["ok"]
    wait_for(lambda: c.status()["state"] == "ENABLED")
    before = c.status()["axes"]
    for payload, code in BAD:
        replies = c.get_json(c.keys.targets, payload)
        assert len(replies) == 1, payload
        r = replies[0]
        assert not r["accepted"] and r["reason"], (payload, r)
        if code:
            assert r["code"] == code, (payload, r)
    time.sleep(0.2)
    after = c.status()
    assert after["faults"] == [] and after["state"] == "ENABLED"
    for a in ("x", "y"):
        assert after["axes"][a]["desired_position_m"] == before[a]["desired_position_m"]
        assert abs(after["axes"][a]["position_m"] - before[a]["position_m"]) < 1e-4


def test_commands_over_zenoh(rig):
    d, c, events = rig
    assert c.command("controller", {"kind": "afc"})["ok"]
    g = c.command("gains")
    assert g["ok"] and g["gains"]["x"]["kind"] == "afc"
    assert c.command("controller", {"kind": "pd"})["ok"]
    assert c.command("disable")["ok"]
    assert wait_for(lambda: c.status()["state"] == "DISABLED")
    r = c.send_target({"id": "while-disabled", "x_m": 0.15})
    assert not r["accepted"] and "DISABLED" in r["reason"]
    assert c.command("enable")["ok"]
    assert c.command("config")["config"]["machine"] == "line1"


def test_telemetry_reaches_a_subscriber_complete(rig):
    d, c, events = rig
    trackers: dict[str, GapTracker] = {}
    lock = threading.Lock()

    def on_batch(axis: str, data: bytes) -> None:
        b = decode_batch(data)
        with lock:
            trackers.setdefault(axis, GapTracker()).add(b)

    sub = c.subscribe_telemetry_bin(on_batch)
    # Until both axes have 2.5 s of rows (10 s at most): the subject is completeness, not the rate, and
    # a fixed 3 s once gave 2416 rows on a loaded machine (the subscription took a while to start).
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        with lock:
            if len(trackers) == 2 and all(g.rows >= 2500 for g in trackers.values()):
                break
        time.sleep(0.1)
    sub.undeclare()
    assert set(trackers) == {"x", "y"}
    for axis, g in trackers.items():
        assert g.rows >= 2500, (axis, g.as_dict())
        assert g.seq_gaps == 0 and g.missing_rows == 0, (axis, g.as_dict())
