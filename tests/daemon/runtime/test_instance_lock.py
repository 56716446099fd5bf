"""One daemon per machine name, HAL endpoint and control socket (issue 10, defect 10).

In-process: the lock files themselves. HIL: two real ``hydrotrack run`` processes against one
real-time emulator; the second is refused, names the first, and touches neither its control socket
nor its plant link.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from daemon.runtime.instance_lock import InstanceLock, InstanceLockError, default_lock_dir, instance_keys, lock_name
from tests.support.hil import TOLERANT_STALE

pytestmark = pytest.mark.timeout(120)


def test_a_second_holder_is_refused_and_named(tmp_path):
    keys = instance_keys("m1", "udp:127.0.0.1:47100", tmp_path / "ctl.sock")
    assert [k for k, _ in keys] == ["machine", "hal", "socket"]
    with InstanceLock.acquire(tmp_path, keys, config="/etc/a.toml") as first:
        record = json.loads((tmp_path / lock_name("machine", "m1")).read_text())
        assert record["pid"] == os.getpid() and record["config"] == "/etc/a.toml" and record["started"]
        # flock is per open file: a second acquire in this process conflicts like another process's.
        for other in (instance_keys("m1", None, None), instance_keys("m2", "udp:127.0.0.1:47100", None),
                      instance_keys("m2", None, tmp_path / "ctl.sock")):
            with pytest.raises(InstanceLockError) as err:
                InstanceLock.acquire(tmp_path, other, config="/etc/b.toml")
            msg = str(err.value)
            assert f"pid {os.getpid()}" in msg and "config /etc/a.toml" in msg and "started 20" in msg
        # A refused acquire holds nothing: m2 alone is free.
        InstanceLock.acquire(tmp_path, instance_keys("m2", None, None)).release()
        assert first.files
    # Released: the next one gets it, and the files stay (an unlinked locked file could be re-created).
    InstanceLock.acquire(tmp_path, keys).release()
    assert (tmp_path / lock_name("machine", "m1")).exists()


def test_a_killed_holder_leaves_no_lock_behind(tmp_path):
    code = ("import sys, time; from daemon.runtime.instance_lock import *;"
            f"InstanceLock.acquire({str(tmp_path)!r}, instance_keys('m1', None, None)); print('held', flush=True);"
            "time.sleep(60)")
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "held"
        with pytest.raises(InstanceLockError, match=f"pid {p.pid}"):
            InstanceLock.acquire(tmp_path, instance_keys("m1", None, None))
    finally:
        p.send_signal(signal.SIGKILL)
        p.wait(5)
    InstanceLock.acquire(tmp_path, instance_keys("m1", None, None)).release()


def test_lock_names_are_file_names_and_the_directory_is_configurable(tmp_path, monkeypatch):
    name = lock_name("socket", "/run/hydrotrack/../x y/" + "z" * 300)
    assert "/" not in name and len(name) < 200 and name.endswith(".lock")
    # Two different paths are two different locks, however the unsafe characters map.
    names = {lock_name("socket", v) for v in ("/a/b", "/a_b", "a_b", "_a_b", "a b", "a\tb")}
    assert len(names) == 6 and all("/" not in n and n.startswith("socket-") for n in names)
    assert default_lock_dir(str(tmp_path)) == tmp_path
    monkeypatch.setenv("RUNTIME_DIRECTORY", "/run/hydrotrack:/run/other")
    assert str(default_lock_dir()) == "/run/hydrotrack"


# -- HIL: two real daemons ---------------------------------------------------------------------------
def test_hil_a_second_daemon_is_refused_and_leaves_the_first_untouched(tmp_path):
    from daemon.config import default_config_path
    from daemon.runtime.process import daemon_process
    from plant_emulator.process import emulator_process

    sock = tmp_path / "ctl.sock"
    with emulator_process(["x", "y"], seed=3, lockstep=False, watchdog_ms=100.0) as emu:
        sets = ["--set", 'hal.backend="emulator"', "--set", f"hal.options.port={emu.port}",
                "--set", "hal.options.timeout_ms=100", "--set", "zenoh.enabled=false", *TOLERANT_STALE]
        with daemon_process(default_config_path(), sock, extra=sets) as first:
            assert first.request("enable")["ok"]
            inode = sock.stat().st_ino
            # Same socket, same emulator; then another socket, same emulator (the HAL endpoint's lock).
            # Another machine name, another socket, the same emulator: the HAL endpoint's lock.
            for second_sock, more, held in ((sock, [], "machine 'line1'"),
                                            (tmp_path / "other.sock", ["--set", 'machine="line2"'],
                                             f"hal 'udp:127.0.0.1:{emu.port}'")):
                with daemon_process(default_config_path(), second_sock, extra=[*sets, *more], wait_ready=False,
                                    lock_dir=tmp_path / "locks") as second:
                    rc = second.proc.wait(20)
                    refused = second.wait_log("start-up refused", 1.0)
                assert rc == 1
                msg = refused["error"]
                print(f"\nrefusal: {msg}")
                assert held in msg
                assert f"pid {first.pid}" in msg and f"config {default_config_path()}" in msg and "started 20" in msg
                assert not second.events("control socket") and not second.events("ready")
                assert not (tmp_path / "other.sock").exists()
            # The first kept its socket (same file), its link and its axes.
            assert sock.stat().st_ino == inode
            time.sleep(0.3)  # a taken-over link would fault sensor_stale within the (widened) 100 ms
            st = first.request("status")
            assert st["state"] == "ENABLED" and st["faults"] == [], st
            assert first.events("fault") == []
        assert not sock.exists()  # the owner removed its socket on exit
        # After the owner is gone (SIGKILL: no clean-up at all), the next daemon starts on the same
        # path: the kernel dropped the lock, and the stale socket file is ours to replace.
        with daemon_process(default_config_path(), sock, extra=sets) as third:
            third.proc.send_signal(signal.SIGKILL)
            third.proc.wait(5)
        assert sock.exists()
        with daemon_process(default_config_path(), sock, extra=sets) as fourth:
            assert fourth.request("status")["ok"]
