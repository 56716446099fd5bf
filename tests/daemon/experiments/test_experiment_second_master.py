"""An experiment is never a second master: on a HAL endpoint a running daemon holds (its instance
lock), the experiment is refused before its backend touches the link, so the axes cannot move
without the daemon knowing it."""

from __future__ import annotations

import socket

import pytest

from daemon.config import load_config
from daemon.experiments.session import ExperimentRefused, experiment_session
from daemon.runtime.instance_lock import InstanceLock
from hal import HalOpenError

pytestmark = pytest.mark.timeout(60)


def _config_on(port: int, lock_dir):
    return load_config(None, ["hal.backend=emulator", "hal.options.host=127.0.0.1", f"hal.options.port={port}",
                              f"loop.lock_dir={str(lock_dir)!r}"])


def test_an_experiment_on_the_running_daemons_link_is_refused_and_sends_nothing(tmp_path):
    # A stand-in for the machine: a UDP socket on loopback that records whatever reaches it.
    machine = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    machine.bind(("127.0.0.1", 0))
    machine.settimeout(0.3)
    port = machine.getsockname()[1]
    cfg = _config_on(port, tmp_path)
    # The running daemon holds the endpoint, exactly as `hydrotrack run` locks it.
    daemon_lock = InstanceLock.acquire(tmp_path, [("hal", f"udp:127.0.0.1:{port}")], config="the daemon")
    try:
        with pytest.raises(ExperimentRefused, match="nothing opened.*already holds"):
            with experiment_session(cfg, "emulator", "x"):
                pytest.fail("the experiment started on a link the daemon holds")
        with pytest.raises(TimeoutError):
            machine.recvfrom(2048)  # not one datagram reached the machine
    finally:
        daemon_lock.release()
        machine.close()


def test_the_lock_is_released_when_the_backend_fails_to_open(tmp_path):
    # With nobody holding the endpoint the experiment takes it (and then fails to reach the absent
    # emulator); afterwards the lock is free again for the daemon.
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cfg = _config_on(port, tmp_path)
    # The lock was taken (before_open) and the open then failed: no emulator listens there.
    with pytest.raises(HalOpenError, match="no emulator"):
        with experiment_session(cfg, "emulator", "x"):
            pytest.fail("the experiment started without an emulator")
    lock = InstanceLock.acquire(tmp_path, [("hal", f"udp:127.0.0.1:{port}")], config="the daemon")
    lock.release()
