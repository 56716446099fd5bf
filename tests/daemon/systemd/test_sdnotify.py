"""The systemd notify protocol against our own datagram sockets, and the unit file that relies on it."""

import configparser
import os
import shutil
import socket
import subprocess
import uuid
from pathlib import Path

import pytest

from daemon.systemd.sdnotify import Notifier

UNIT = Path(__file__).resolve().parents[3] / "config" / "hydrotrack.service"


def _receiver(address):
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(address)
    sock.settimeout(1.0)
    return sock


@pytest.fixture
def path_socket(tmp_path, monkeypatch):
    path = str(tmp_path / "notify.sock")
    sock = _receiver(path)
    monkeypatch.setenv("NOTIFY_SOCKET", path)
    yield sock
    sock.close()


@pytest.fixture
def abstract_socket(monkeypatch):
    name = f"hydrotrack-test-{uuid.uuid4().hex}"
    sock = _receiver("\0" + name)
    monkeypatch.setenv("NOTIFY_SOCKET", "@" + name)
    yield sock
    sock.close()


def test_exact_datagrams_on_a_filesystem_socket(path_socket):
    n = Notifier()
    assert n.enabled
    assert n.ready()
    assert path_socket.recv(4096) == b"READY=1"
    assert n.status("homing axis x")
    assert path_socket.recv(4096) == b"STATUS=homing axis x"
    assert n.watchdog()
    assert path_socket.recv(4096) == b"WATCHDOG=1"
    assert n.stopping()
    assert path_socket.recv(4096) == b"STOPPING=1"
    assert (n.sent, n.failures) == (4, 0)
    n.close()


def test_abstract_socket_and_compound_messages(abstract_socket):
    n = Notifier()
    assert n.enabled
    n.ready(status="running")
    assert abstract_socket.recv(4096) == b"READY=1\nSTATUS=running"
    n.send(STATUS="two\nlines", EXTEND_TIMEOUT_USEC=5_000_000, READY=True)
    assert abstract_socket.recv(4096) == b"STATUS=two lines\nEXTEND_TIMEOUT_USEC=5000000\nREADY=1"
    n.reloading()
    fields = dict(line.split("=", 1) for line in abstract_socket.recv(4096).decode().split("\n"))
    assert fields["RELOADING"] == "1" and int(fields["MONOTONIC_USEC"]) > 0
    n.watchdog_trigger()
    assert abstract_socket.recv(4096) == b"WATCHDOG=trigger"
    n.close()


def test_no_socket_means_disabled_and_silent(monkeypatch):
    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    n = Notifier()
    assert not n.enabled
    assert not n.ready() and not n.watchdog() and not n.status("x") and not n.stopping()
    assert not n.send(READY=1) and not n.reloading()
    assert (n.sent, n.failures) == (0, 0)
    # Relative paths and vsock addresses are not usable sockets either.
    assert not Notifier({"NOTIFY_SOCKET": "relative.sock"}).enabled
    assert not Notifier({"NOTIFY_SOCKET": "vsock:2:1234"}).enabled


@pytest.mark.parametrize("unlink", [True, False])
def test_a_vanished_socket_only_counts_failures(tmp_path, unlink):
    path = tmp_path / "gone.sock"
    receiver = _receiver(str(path))
    n = Notifier({"NOTIFY_SOCKET": str(path)})
    assert n.watchdog()
    receiver.close()  # ECONNREFUSED while the file remains, ENOENT once it is unlinked
    if unlink:
        path.unlink()
    assert not n.watchdog()
    assert not n.ready()
    assert (n.sent, n.failures) == (1, 2)
    assert isinstance(n.last_error, OSError)


@pytest.mark.parametrize("env, expected", [
    ({"WATCHDOG_USEC": "2000000"}, 2.0),
    ({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": str(os.getpid())}, 2.0),
    ({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": str(os.getpid() + 1)}, None),
    ({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "not-a-pid"}, None),
    ({"WATCHDOG_USEC": "0"}, None),
    ({"WATCHDOG_USEC": "-5"}, None),
    ({"WATCHDOG_USEC": "soon"}, None),
    ({}, None),
])
def test_watchdog_interval(env, expected):
    assert Notifier(env).watchdog_interval_s() == expected


def test_unset_environment_hides_the_socket_from_children(path_socket, monkeypatch):
    monkeypatch.setenv("WATCHDOG_USEC", "1000000")
    monkeypatch.setenv("WATCHDOG_PID", str(os.getpid()))
    n = Notifier(unset_environment=True)
    assert "NOTIFY_SOCKET" not in os.environ and "WATCHDOG_USEC" not in os.environ
    assert n.watchdog_interval_s() == 1.0  # we keep what we read
    assert n.watchdog()
    assert path_socket.recv(4096) == b"WATCHDOG=1"
    n.close()


# -- the unit file ------------------------------------------------------------------------------


def test_unit_file_keys_that_matter():
    unit = configparser.ConfigParser(strict=False, interpolation=None)
    unit.optionxform = str  # systemd keys are case-sensitive
    unit.read(UNIT)
    svc = unit["Service"]
    assert svc["Type"] == "notify" and svc["NotifyAccess"] == "main"
    assert svc["WatchdogSec"] == "2s"
    assert svc["Restart"] == "on-failure"
    assert svc["LimitRTPRIO"] == "95" and svc["LimitMEMLOCK"] == "512M"
    # CAP_IPC_LOCK would ignore LimitMEMLOCK (issue 10, defect 3: locked memory must be bounded).
    assert "CAP_IPC_LOCK" not in svc["AmbientCapabilities"] and "CAP_IPC_LOCK" not in svc["CapabilityBoundingSet"]
    assert svc["ExecStart"].startswith("/opt/hydrotrack/.venv/bin/hydrotrack run --config ")
    assert svc.get("RestrictRealtime", "no") == "no"  # would forbid SCHED_FIFO on the loop thread
    assert "CPUSchedulingPolicy" not in svc  # only the loop thread is real-time
    sandboxing = {"ProtectSystem": "strict", "ProtectHome": "yes", "PrivateTmp": "yes",
                  "NoNewPrivileges": "yes", "ProtectKernelTunables": "yes", "ProtectKernelModules": "yes",
                  "ProtectControlGroups": "yes", "RestrictNamespaces": "yes", "LockPersonality": "yes"}
    assert {k: svc.get(k) for k in sandboxing} == sandboxing
    assert unit["Install"]["WantedBy"] == "multi-user.target"


@pytest.mark.skipif(shutil.which("systemd-analyze") is None or not Path("/usr/lib/systemd/system").is_dir(),
                    reason="needs systemd-analyze and the system's unit directory")
def test_unit_file_passes_systemd_analyze_verify(tmp_path):
    # A throw-away root: the system's units (sysinit.target etc.), our unit, and a stand-in for the
    # ExecStart binary, which verify insists exists and is executable.
    shutil.copytree("/usr/lib/systemd/system", tmp_path / "usr/lib/systemd/system", symlinks=True)
    exe = tmp_path / "opt/hydrotrack/.venv/bin/hydrotrack"
    exe.parent.mkdir(parents=True)
    exe.write_text("#!/bin/sh\n")
    exe.chmod(0o755)
    (tmp_path / "etc/systemd/system").mkdir(parents=True)
    shutil.copy(UNIT, tmp_path / "etc/systemd/system/hydrotrack.service")
    result = subprocess.run(["systemd-analyze", "verify", f"--root={tmp_path}",
                             "/etc/systemd/system/hydrotrack.service"],
                            capture_output=True, text=True, timeout=20)
    # verify exits 0 even on unknown keys or bad values; it only warns, so stderr must be empty too.
    assert result.returncode == 0 and result.stderr == "", result.stderr
