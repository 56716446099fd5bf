"""The companion's life: attach to the daemon's shared memory, serve Zenoh and the control socket,
say ``ready``, and end when the daemon does.

Command line (built by ``daemon.runtime.face.companion_argv``, never typed by a person): the
socketpair's fd, the segment names, the control socket path, the log settings. The config comes
on stdin as the daemon validated it (JSON), so both processes run on the same values even if the
file changed in between.

It dies with the daemon: ``PR_SET_PDEATHSIG`` (SIGKILL when the daemon's thread that spawned it
ends, a kill -9 included) and end of file on the socketpair (a clean stop). SIGINT is ignored (a
Ctrl-C at a terminal reaches the whole process group; the daemon stops us after its controlled
stop); SIGTERM ends it cleanly (the daemon respawns it).
"""

from __future__ import annotations

import argparse
import ctypes
import ctypes.util
import os
import signal
import socket
import sys
import threading
from pathlib import Path

from daemon.config import DaemonConfig
from daemon.exit_codes import FAILED, USAGE

_PR_SET_PDEATHSIG = 1
_SWITCH_INTERVAL_S = 5e-4


def _die_with_parent(parent_pid: int) -> bool:
    """SIGKILL us when the daemon goes; False if it is already gone."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    except (OSError, AttributeError):
        pass  # not Linux: the socketpair's end of file still ends us
    return os.getppid() == parent_pid


def parse(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m daemon.companion",
                                description="hydrotrack's network face (spawned by `hydrotrack run`)")
    p.add_argument("--fd", type=int, required=True)
    p.add_argument("--parent-pid", type=int, required=True)
    p.add_argument("--socket", required=True)
    for key in ("tel", "req", "rep", "ev"):
        p.add_argument(f"--{key}", required=True)
    p.add_argument("--log-level", default="info")
    p.add_argument("--json-lines", dest="json_lines", action="store_true", default=None)
    p.add_argument("--no-json-lines", dest="json_lines", action="store_false")
    p.add_argument("--journal", choices=("auto", "on", "off"), default="auto")
    return p.parse_args(argv)


def _ordinary_priority() -> None:
    """SCHED_OTHER: the daemon's threads are SCHED_FIFO 1 because they share the loop's GIL
    (``daemon/timing/rt.py``, ``setup_helper_threads``), and we inherit that from the thread that
    spawned us. Here no thread shares that GIL, so none needs it, and a FIFO companion would take
    a core from every ordinary process (the plant emulator in development) for as long as it
    computes: its start-up alone is a second of imports. Lowering is always permitted. With
    ``zenoh.worker_priority`` > 0 the network service's threads and Zenoh's runtime threads run at
    that FIFO priority (``daemon.net.workers.set_fifo``): targets get through a flood faster, but the
    flood then sets the FIFO load of the housekeeping CPUs, so it is off by default (docs/zenoh.md)."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (OSError, AttributeError):
        pass


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    if not _die_with_parent(args.parent_pid):
        return FAILED
    _ordinary_priority()  # before the imports
    # A thread waiting for the GIL waits out the holder's switch interval (5 ms by default): the
    # targets worker must not wait that long behind the telemetry publisher.
    sys.setswitchinterval(_SWITCH_INTERVAL_S)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from daemon.systemd.logging import configure_logging, get_logger

    configure_logging(args.log_level, args.json_lines, journal={"auto": None, "on": True, "off": False}[args.journal])
    log = get_logger("hydrotrack.face")
    try:
        cfg = DaemonConfig.model_validate_json(sys.stdin.buffer.read())
    except ValueError as err:
        log.error("network face: the config from the daemon is not valid", error=str(err))
        return USAGE
    sock = socket.socket(fileno=args.fd)
    names = {k: getattr(args, k) for k in ("tel", "req", "rep", "ev")}
    from daemon.companion.handle import ShmHandle
    from daemon.runtime.shm import ShmLayoutError

    try:
        handle = ShmHandle(cfg.machine, tuple(cfg.axes), names, sock, cfg.loop.telemetry_rows).start()
    except (ShmLayoutError, FileNotFoundError) as err:
        log.error("start-up failed: shared memory", error=str(err))
        return FAILED
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    return _serve(cfg, handle, Path(args.socket), log, stop)


def _serve(cfg: DaemonConfig, handle, sock_path: Path, log, stop: threading.Event) -> int:
    from daemon.runtime.control_socket import ControlServer
    from daemon.runtime.face import HEARTBEAT_S

    zsvc = server = None
    try:
        if cfg.zenoh.enabled:
            from daemon.net.service import ZenohService
            from daemon.net.session import NetError

            try:  # its threads and Zenoh's at zenoh.worker_priority (0: ordinary, the default)
                zsvc = ZenohService(handle, cfg, priority=cfg.zenoh.worker_priority).start()
            except NetError as err:
                log.error("start-up failed: zenoh", error=str(err))
                handle.notify("failed", error=f"zenoh: {err}")
                return FAILED
            log.info("zenoh", mode=cfg.zenoh.mode, listen=list(cfg.zenoh.listen),
                     connect=list(cfg.zenoh.connect), config_file=cfg.zenoh.config_file,
                     prefix=f"hydrotrack/{cfg.machine}")
        srv = ControlServer(sock_path, handle, cfg, log)
        try:
            srv.start()
        except OSError as err:
            log.error("start-up failed: control socket", path=str(sock_path), error=str(err))
            handle.notify("failed", error=f"control socket {sock_path}: {err}")
            return FAILED
        server = srv
        log.info("control socket", path=str(sock_path))
        handle.notify("ready", zenoh=cfg.zenoh.enabled, control_socket=str(sock_path), pid=os.getpid())
        while not stop.is_set() and not handle.parent_gone.is_set():
            stop.wait(HEARTBEAT_S)
            handle.notify("alive")  # the daemon kills a companion that falls silent (hung)
        return 0
    finally:
        if zsvc is not None:
            zsvc.close()
        if server is not None:
            server.close()
        handle.close()
