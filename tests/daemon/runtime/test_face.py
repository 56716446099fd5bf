"""Killing the companion (the network face's process) does not disturb the loop.

Hardware in the loop on loopback: the real-time emulator, ``hydrotrack run`` with Zenoh on a
test-chosen 127.0.0.1 port and a stand-in for systemd's notify socket. The companion is killed
with SIGKILL twice: while both axes hold, and in the middle of a move. Each time: no fault on any
axis, the daemon says the face is lost (log, systemd STATUS) and keeps feeding the watchdog
(the loop's progress), the face comes back (respawned), ``status`` over the respawned control
socket tells the loss, and targets over Zenoh work again. A move in progress finishes.
"""

from __future__ import annotations

import os
import signal
import socket
import time

import pytest

from daemon.config import default_config_path, load_config
from daemon.demo.run import free_tcp_port
from daemon.net.client import DaemonClient
from daemon.runtime.process import daemon_process
from plant_emulator.process import emulator_process
from tests.support.hil import TOLERANT_STALE, NotifySocket

pytestmark = pytest.mark.timeout(180)


def _eventually(pred, timeout_s: float = 2.0):
    """The notify socket's reader thread runs on its own: a datagram sent may not be collected yet."""
    deadline = time.monotonic() + timeout_s
    while not (got := pred()) and time.monotonic() < deadline:
        time.sleep(0.01)
    return got


def _send_until_answered(c: DaemonClient, target: dict, timeout_s: float = 20.0) -> dict:
    """The client's Zenoh session finds the respawned companion on its own; until then no reply."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return c.send_target(target, timeout_s=2.0)
        except Exception:  # no reply yet (the face is still coming back)
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def _kill_face_and_wait_back(d, notify: NotifySocket) -> dict:
    st = d.request("status")
    old = st["face"]
    start = len(d.logs)
    t_kill = time.monotonic()
    os.kill(old["pid"], signal.SIGKILL)
    lost = d.wait_log("network face lost", 5.0, start=start)
    assert lost["how"] == "killed by signal 9" and lost["pid"] == old["pid"]
    d.wait_log("network face back", 30.0, start=start)
    t_back = time.monotonic()
    # systemd heard of it, and the watchdog went on being fed by the loop meanwhile
    assert _eventually(lambda: [t for t in notify.times("STATUS", "network face lost") if t_kill <= t <= t_back])
    pings = [t for t in notify.times("WATCHDOG") if t_kill - 1.0 <= t <= t_back]
    pings.append(t_back)
    gaps = [b - a for a, b in zip(pings, pings[1:], strict=False)]
    assert gaps and max(gaps) < 1.0, f"the watchdog (1 s) went unfed for {max(gaps, default=0):.3f} s"
    st = d.request("status")  # the respawned companion serves the control socket again
    face = st["face"]
    assert face["state"] == "up" and face["pid"] != old["pid"]
    assert face["lost_total"] == old["lost_total"] + 1 and face["restarts"] == old["restarts"] + 1
    assert face["last_loss"]["how"] == "killed by signal 9" and face["last_loss"]["was"] == "up"
    assert face["companion"] == {"events_lost": 0, "requests_refused": 0, "replies_refused": 0}
    faults = [(o.get("axis"), o.get("code"), o.get("message")) for o in d.logs[start:] if o.get("event") == "fault"]
    assert not faults, f"a fault while the face was gone: {faults}"
    return st


def test_killing_the_companion_leaves_the_axes_alone_and_it_comes_back(tmp_path):
    notify = NotifySocket(tmp_path / "notify.sock")
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    # The emulator shares this machine's CPUs with the respawned companion (a Python start-up, a
    # burst of CPU) and the rest of the suite; the sensors of a real machine do not. The stale
    # time-out is the tolerant one (tests/support/hil.py): this test is about the loop, not sensor_stale.
    sets = ["--set", "zenoh.enabled=true", "--set", f'zenoh.listen=["{ep}"]', *TOLERANT_STALE]
    try:
        with emulator_process(["x", "y"], seed=6, lockstep=False, watchdog_ms=100.0) as emu:
            sets += ["--set", "hal.backend=emulator", "--set", f"hal.options.port={emu.port}"]
            env = {"NOTIFY_SOCKET": notify.path, "WATCHDOG_USEC": "1000000"}
            with daemon_process(default_config_path(), tmp_path / "ctl.sock", extra=sets, env=env) as d:
                assert _eventually(lambda: notify.times("READY"))  # both up: the loop's axes and the face
                with DaemonClient(load_config(), connect=[ep], timeout_s=3.0) as c:
                    assert c.alive(10.0)
                    assert c.command("enable")["ok"]
                    assert c.send_target({"id": "hold-1", "x_m": 0.16, "y_m": 0.14})["accepted"]
                    d.wait_log("in_position", 5.0, lambda o: o.get("target_id") == "hold-1")

                    # 1. Both axes holding.
                    st = _kill_face_and_wait_back(d, notify)
                    assert {a: s["state"] for a, s in st["axes"].items()} == {"x": "ENABLED", "y": "ENABLED"}
                    assert abs(st["axes"]["x"]["position_m"] - 0.16) < 5e-4
                    assert abs(st["axes"]["y"]["position_m"] - 0.14) < 5e-4
                    assert st["faults"] == []
                    reply = _send_until_answered(c, {"id": "after-1", "x_m": 0.12, "y_m": 0.15})
                    assert reply["accepted"], reply
                    d.wait_log("in_position", 5.0, lambda o: o.get("target_id") == "after-1")

                    # 2. In the middle of a move: it finishes its planned trajectory.
                    assert c.send_target({"id": "moving-1", "x_m": 0.17, "y_m": 0.13, "move_time_s": 2.0})["accepted"]
                    time.sleep(0.3)
                    st = _kill_face_and_wait_back(d, notify)
                    d.wait_log("in_position", 5.0, lambda o: o.get("target_id") == "moving-1")
                    st = d.request("status")
                    assert abs(st["axes"]["x"]["position_m"] - 0.17) < 5e-4 and st["faults"] == []
                    reply = _send_until_answered(c, {"id": "after-2", "x_m": 0.15, "y_m": 0.15})
                    assert reply["accepted"], reply
                    d.wait_log("in_position", 5.0, lambda o: o.get("target_id") == "after-2")
                assert d.stop() == 0
                assert not d.events("fault")
    finally:
        notify.close()


def test_the_segments_of_a_dead_daemon_are_swept_and_a_live_ones_are_not(tmp_path):
    from daemon.runtime.face import sweep_stale_segments

    gone = _dead_pid()
    names = [f"hydrotrack-{gone}-0123abcd-tel", f"hydrotrack-{gone}-0123abcd-g3-req",
             f"hydrotrack-{os.getpid()}-89abcdef-tel", f"hydrotrack-{os.getppid()}-89abcdef-tel",
             "hydrotrack-notapid-tel", "1234.zenoh"]
    for n in names:
        (tmp_path / n).write_bytes(b"\0" * 64)
    removed = sweep_stale_segments(tmp_path)
    assert sorted(removed) == sorted(names[:2])
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(names[2:])


def _dead_pid() -> int:
    import subprocess

    p = subprocess.Popen(["true"])
    p.wait()
    return p.pid  # reaped: no process has this pid now (reuse within the test is vanishingly unlikely)


def test_a_hung_companion_is_killed_and_respawned(tmp_path):
    """SIGSTOP: alive but silent (as a deadlocked face would be). The daemon kills it after
    ``UNRESPONSIVE_S`` and respawns it; the axes are untouched meanwhile."""
    from daemon.runtime.face import UNRESPONSIVE_S

    with daemon_process(default_config_path(), tmp_path / "ctl.sock", extra=["--set", "zenoh.enabled=false"]) as d:
        assert d.request("enable")["ok"]
        pid = d.request("status")["face"]["pid"]
        start = len(d.logs)
        os.kill(pid, signal.SIGSTOP)
        try:
            t0 = time.monotonic()
            hung = d.wait_log("network face unresponsive", UNRESPONSIVE_S + 5.0, start=start)
            assert UNRESPONSIVE_S - 0.5 <= time.monotonic() - t0 and hung["pid"] == pid
            d.wait_log("network face back", 30.0, start=start)
        finally:
            try:
                os.kill(pid, signal.SIGKILL)  # ours to clean up if the daemon did not
            except ProcessLookupError:
                pass
        st = d.request("status")
        assert st["face"]["last_loss"]["how"] == "killed by signal 9 (by the daemon: unresponsive for 5 s)"
        assert st["faults"] == [] and {a["state"] for a in st["axes"].values()} == {"ENABLED"}
        assert not d.events("fault")


def test_a_first_companion_that_cannot_start_fails_the_start_with_its_reason(tmp_path):
    """The control socket's path is served by another process (outside the instance lock's reach:
    another lock directory): the companion refuses it, and the daemon exits 1 without READY."""
    sock_path = tmp_path / "ctl.sock"
    squatter = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    squatter.bind(str(sock_path))
    squatter.listen(1)
    notify = NotifySocket(tmp_path / "notify.sock")
    try:
        with daemon_process(default_config_path(), sock_path, extra=["--set", "zenoh.enabled=false"],
                            env={"NOTIFY_SOCKET": notify.path}, wait_ready=False,
                            lock_dir=tmp_path / "other-locks") as d:
            rc = d.proc.wait(30)
            failed = d.wait_log("start-up failed: network face", 1.0)
        assert rc == 1
        assert "is served by another process" in failed["error"]
        assert not d.events("ready") and not notify.times("READY")
        assert _eventually(lambda: notify.times("STATUS", "start-up failed: network face"))
    finally:
        squatter.close()
        notify.close()


class _Runtime:
    """The daemon's handle as the face thread sees it: records what reaches ``submit_target``."""

    def __init__(self) -> None:
        self.submitted: list = []

    def submit_target(self, request):
        from daemon.runtime.api import TargetResult

        self.submitted.append(request)
        return TargetResult(True, "", False, 0.2)


@pytest.mark.parametrize("positions, why", [
    ({"x": 5.0}, "outside the soft limits"),
    ({"x": float("nan")}, "not finite"),
    ({"x": "0.1"}, "must be a number"),
    ({"x": True}, "must be a number"),
    ({"z": 0.1}, "unknown"),
    ({}, "no axis position"),
])
def test_a_target_from_the_companion_is_checked_again_before_it_is_planned(positions, why):
    """Shared memory is writable by any process of the service's user: a bad target that got past
    the companion (a bug, a forged message) is refused by the process that moves the axes."""
    import json

    from daemon.runtime.face import FaceLink, encode
    from daemon.runtime.targets import TargetValidator
    from daemon.systemd.logging import get_logger

    cfg = load_config()
    runtime = _Runtime()
    link = FaceLink(runtime, "unused", "unused-tel", lambda names, fd: [], b"", get_logger("test"),
                    validator=TargetValidator.from_config(cfg))
    msg = json.loads(encode({"id": 7, "op": "target", "target": {"id": "t1", "positions_m": positions}}))
    reply = link._handle(msg)["result"]
    assert not reply["accepted"] and why in reply["reason"] and "refused by the control process" in reply["reason"]
    assert runtime.submitted == [] and link.refused_targets == 1
    good = json.loads(encode({"id": 8, "op": "target", "target": {"id": "t2", "positions_m": {"x": 0.12}}}))
    assert link._handle(good)["result"]["accepted"] and len(runtime.submitted) == 1


class _Log:
    """A structlog stand-in that keeps (level, event, fields)."""

    def __init__(self) -> None:
        self.lines: list[tuple[str, str, dict]] = []

    def __getattr__(self, level: str):
        return lambda event, **kw: self.lines.append((level, event, kw))


def test_a_companion_that_keeps_dying_is_respawned_with_a_doubling_back_off_and_its_segments_go():
    import sys

    from daemon.runtime.face import BACKOFF_FIRST_S, SHM_DIR, FaceLink, new_base_name

    log = _Log()
    base = new_base_name()
    link = FaceLink(_Runtime(), base, f"{base}-tel", lambda names, fd: [sys.executable, "-c", "raise SystemExit(3)"],
                    b"", log).start()
    try:
        assert not link.wait_first(10.0)  # it ended before it was ready: a failed start for the caller
        assert link.first_failure == "the network face exited before it was ready (exit code 3)"
        deadline = time.monotonic() + 20.0
        while link.lost_total < 4 and time.monotonic() < deadline:
            time.sleep(0.02)
    finally:
        link.close()
    delays = [kw["respawn_in_s"] for level, event, kw in log.lines if event == "network face lost"]
    assert len(delays) >= 4
    for k, d in enumerate(delays[:4]):  # 0.2, 0.4, 0.8, 1.6 s (rounded to the ms when logged)
        assert abs(d - BACKOFF_FIRST_S * 2 ** k) <= 0.002, delays
    assert link.status()["last_loss"]["how"] == "exit code 3" and link.state == "stopped"
    assert not [p for p in SHM_DIR.iterdir() if p.name.startswith(base)]  # every generation's segments unlinked
