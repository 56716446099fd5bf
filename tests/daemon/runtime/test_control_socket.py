"""The local control socket under hostile clients (issue 10, defect 3).

In-process: a ``ControlServer`` over a stand-in handle, for the cap, the size check while reading,
the idle time-out and the single thread. HIL: a live daemon with the real-time emulator, 200 idle
connections and a 50 MB line, then no axis faulted, status answers, and locked memory (VmLck) did
not grow. The HIL test stops opening connections as soon as locked memory has grown past its bound,
so on a daemon that locks a stack per client it fails without locking gigabytes.
"""

from __future__ import annotations

import json
import socket
import threading
import time
from pathlib import Path

import pytest

from daemon.config import load_config
from daemon.runtime.control_socket import MAX_REQUEST_BYTES, ControlServer, read_line, request
from tests.support.hil import TOLERANT_STALE

pytestmark = pytest.mark.timeout(120)


class _Log:
    def info(self, *a, **k) -> None:
        pass

    warning = error = info


class _Handle:
    def __init__(self) -> None:
        self.calls: list[str] = []

    def command(self, name, args):
        self.calls.append(name)
        return {"ok": True, "cmd": name}


@pytest.fixture
def server(tmp_path):
    cfg = load_config()
    h = _Handle()
    srv = ControlServer(tmp_path / "ctl.sock", h, cfg, _Log(), max_connections=4, idle_timeout_s=0.5)
    srv.start()
    yield srv, h
    srv.close()


def _connect(path: Path, timeout_s: float = 2.0) -> socket.socket:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(timeout_s)
    s.connect(str(path))
    return s


_read_line = read_line


def _is_closed(s: socket.socket, timeout_s: float = 2.0) -> bool:
    s.settimeout(timeout_s)
    try:
        while True:
            if not s.recv(65536):
                return True
    except TimeoutError:
        return False
    except OSError:
        return True


def test_requests_are_answered_and_pipelined_requests_in_order(server):
    srv, h = server
    s = _connect(srv.path)
    s.sendall(b'{"cmd": "status"}\n{"cmd": "gains"}\n')
    f = s.makefile("rb")
    assert json.loads(f.readline()) == {"ok": True, "cmd": "status"}
    assert json.loads(f.readline()) == {"ok": True, "cmd": "gains"}
    assert request(srv.path, {"cmd": "config"})["cmd"] == "config"
    s.close()


def test_the_connection_past_the_cap_gets_an_error_line_and_is_closed(server):
    srv, _ = server
    held = [_connect(srv.path) for _ in range(4)]
    time.sleep(0.1)
    extra = _connect(srv.path)
    reply = json.loads(_read_line(extra))
    assert reply["ok"] is False and "too many control connections (4 open" in reply["error"]
    assert _is_closed(extra)
    assert srv.open_connections == 4 and srv.counters["refused_full"] == 1
    for s in held:
        s.close()
    time.sleep(0.3)
    assert request(srv.path, {"cmd": "status"})["ok"]  # a slot is free again


def test_a_long_line_is_refused_after_reading_at_most_64_KiB_plus_one(server):
    srv, h = server
    s = _connect(srv.path, timeout_s=5.0)
    sent = 0
    chunk = b"x" * 65536
    try:
        while sent < 50 * 1024 * 1024:  # the server closes long before; never more than 50 MB
            sent += s.send(chunk)
    except OSError:
        pass  # EPIPE / ECONNRESET: the server closed on us, as it should
    reply = _read_line(s)
    assert sent < 4 * 1024 * 1024, f"the server kept reading a line of {sent} bytes"
    assert json.loads(reply) == {"ok": False, "error": f"request larger than {MAX_REQUEST_BYTES} bytes; "
                                                      "connection closed"}
    assert srv.counters["refused_too_long"] == 1 and h.calls == []
    assert srv.counters["bytes_in"] <= MAX_REQUEST_BYTES + 1  # the server's own count, not the kernel's buffers
    s.close()
    # A line of exactly the limit, newline included, is still a request (not JSON here: its own error).
    s = _connect(srv.path)
    s.sendall(b" " * (MAX_REQUEST_BYTES - 1) + b"\n")
    assert "not valid JSON" in json.loads(_read_line(s))["error"]
    s.close()


def test_idle_and_slow_clients_are_closed_after_the_idle_timeout(server):
    srv, _ = server
    idle = _connect(srv.path)
    slow = _connect(srv.path)
    t0 = time.monotonic()
    try:
        for _ in range(8):  # a byte every 0.1 s, never a newline: progress, but no request
            slow.send(b" ")
            time.sleep(0.1)
    except OSError:
        pass  # closed on us after 0.5 s: the point
    reply = json.loads(_read_line(idle))
    assert "no complete request within 0.5 s" in reply["error"]
    assert _is_closed(idle) and _is_closed(slow)
    assert time.monotonic() - t0 < 2.0
    assert srv.counters["timed_out"] == 2 and srv.open_connections == 0


def test_no_thread_per_connection(server):
    srv, _ = server
    before = threading.active_count()
    socks = [_connect(srv.path) for _ in range(4)]
    time.sleep(0.1)
    assert threading.active_count() == before
    for s in socks:
        s.close()


def test_close_removes_only_its_own_socket_file(tmp_path):
    cfg = load_config()
    path = tmp_path / "ctl.sock"
    srv = ControlServer(path, _Handle(), cfg, _Log())
    srv.start()
    other = ControlServer(path, _Handle(), cfg, _Log())
    with pytest.raises(OSError, match="served by another process"):
        other.start()  # a live socket is never replaced
    other.close()
    assert path.exists()  # the refused one did not remove it
    srv.close()
    assert not path.exists()


# -- HIL: a live daemon ----------------------------------------------------------------------------
N_IDLE = 200
VMLCK_GROWTH_BOUND_KB = 16 * 1024  # one 8 MB locked stack per client would pass this at the 3rd


def test_hil_200_idle_connections_and_a_50_MB_line_leave_the_axes_enabled(tmp_path):
    from bench.control_socket import proc_status, send_big_line
    from daemon.config import default_config_path
    from daemon.runtime.process import daemon_process
    from plant_emulator.process import emulator_process

    sets = ["--set", 'hal.backend="emulator"', "--set", "hal.options.timeout_ms=100",
            "--set", "zenoh.enabled=false", *TOLERANT_STALE]
    with emulator_process(["x", "y"], seed=3, lockstep=False, watchdog_ms=100.0) as emu:
        with daemon_process(default_config_path(), tmp_path / "ctl.sock",
                            extra=[*sets, "--set", f"hal.options.port={emu.port}"]) as d:
            assert d.request("enable")["ok"]
            time.sleep(0.3)
            base = proc_status(d.pid)
            socks, refused = [], 0
            try:
                for i in range(N_IDLE):
                    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
                    s.settimeout(2.0)
                    try:
                        s.connect(str(d.socket_path))
                        socks.append(s)
                    except OSError:
                        s.close()
                        refused += 1
                    if i % 10 == 9:  # stop early, bounded, on a daemon that locks memory per client
                        time.sleep(0.05)
                        grown = proc_status(d.pid)["VmLck"] - base["VmLck"]
                        assert grown <= VMLCK_GROWTH_BOUND_KB, f"VmLck grew {grown} kB after {i + 1} clients"
                time.sleep(0.5)
                during = proc_status(d.pid)
                # Every slot is held: a technician is told so, in one line, and nothing is queued.
                st = d.request("status")
                assert st["ok"] is False and "too many control connections" in st["error"], st
            finally:
                for s in socks:
                    s.close()
            sent, reply = send_big_line(d.socket_path, 50 * 1024 * 1024)
            assert b"request larger than" in reply
            assert sent < 4 * 1024 * 1024, f"the daemon read {sent} bytes of one line"
            time.sleep(0.3)
            st = d.request("status")
            after = proc_status(d.pid)
            print(f"\nVmLck kB: at rest {base['VmLck']}, 200 clients {during['VmLck']}, after 50 MB line "
                  f"{after['VmLck']}; threads {base['Threads']} -> {during['Threads']}; refused {refused}")
            assert st["faults"] == [] and st["state"] == "ENABLED", st
            assert d.events("fault") == []
            assert during["VmLck"] - base["VmLck"] <= VMLCK_GROWTH_BOUND_KB
            assert after["VmLck"] - base["VmLck"] <= VMLCK_GROWTH_BOUND_KB
            assert during["Threads"] == base["Threads"]
            assert base["VmLck"] < 512 * 1024, "over the unit's LimitMEMLOCK=512M: update the unit"
