"""``python -m bench control-socket``: locked memory and health of a live daemon under a control-socket
attack (issue 10, defect 3): VmLck / VmRSS / threads of the daemon process at rest, with 200 idle
connections open, and after one 50 MB line; whether any axis faulted and whether status still answers.

By name only (it starts two processes and holds 200 connections): ``python -m bench control-socket``.
"""

from __future__ import annotations

import socket
import tempfile
import time
from pathlib import Path

from bench import BenchOptions, benchmark

N_IDLE = 200
BIG_LINE_BYTES = 50 * 1024 * 1024


def proc_status(pid: int) -> dict[str, int]:
    """VmLck, VmRSS (kB) and Threads of a process, from /proc/<pid>/status."""
    out = {}
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            key, _, value = line.partition(":")
            if key in ("VmLck", "VmRSS", "Threads"):
                out[key] = int(value.split()[0])
    return out


def open_idle(path: Path, n: int) -> tuple[list[socket.socket], int]:
    """``n`` connection attempts that send nothing; returns (sockets still open, attempts refused:
    connect failed, or the daemon answered and closed at once)."""
    socks, refused = [], 0
    for _ in range(n):
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.settimeout(2.0)
        try:
            s.connect(str(path))
        except OSError:
            s.close()
            refused += 1
            continue
        socks.append(s)
    time.sleep(0.5)
    kept = []
    for s in socks:
        s.setblocking(False)
        try:
            s.recv(4096)  # it returned: an error line or EOF, the daemon refused the connection
            closed = True
        except BlockingIOError:
            closed = False
        except OSError:
            closed = True
        if closed:
            refused += 1
            s.close()
        else:
            kept.append(s)
    return kept, refused


def send_big_line(path: Path, nbytes: int, timeout_s: float = 10.0) -> tuple[int, bytes]:
    """Send up to ``nbytes`` of one line (no newline until the end); returns (bytes the daemon took
    before it closed, its reply)."""
    chunk = b"x" * (1 << 20)
    sent = 0
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(timeout_s)
        s.connect(str(path))
        try:
            while sent < nbytes:
                sent += s.send(chunk[: min(len(chunk), nbytes - sent)])
            s.sendall(b"\n")
        except OSError:
            pass
        reply = b""
        try:
            while not reply.endswith(b"\n"):
                data = s.recv(65536)
                if not data:
                    break
                reply += data
        except OSError:
            pass
    return sent, reply


@benchmark("control-socket", default=False)
def control_socket(opts: BenchOptions) -> dict:
    from daemon.config import default_config_path
    from daemon.runtime.process import daemon_process
    from plant_emulator.process import emulator_process

    figures: dict = {}
    with tempfile.TemporaryDirectory() as tmp, emulator_process(["x", "y"], seed=3, lockstep=False,
                                                                 watchdog_ms=100.0) as emu:
        sets = ["--set", 'hal.backend="emulator"', "--set", f"hal.options.port={emu.port}",
                "--set", "zenoh.enabled=false", "--set", "loop.auto_enable=true"]
        with daemon_process(default_config_path(), Path(tmp) / "ctl.sock", extra=sets) as d:
            time.sleep(1.0)
            figures["at_rest"] = proc_status(d.pid)
            socks, refused = open_idle(d.socket_path, N_IDLE)
            time.sleep(1.5)
            figures["idle_kept_open"] = len(socks)
            figures["idle_refused"] = refused
            figures["with_200_idle"] = proc_status(d.pid)
            for s in socks:
                s.close()
            time.sleep(0.5)
            sent, reply = send_big_line(d.socket_path, BIG_LINE_BYTES)
            figures["big_line_bytes_taken"] = sent
            figures["big_line_reply"] = reply.decode(errors="replace").strip()[:200]
            time.sleep(0.5)
            figures["after_big_line"] = proc_status(d.pid)
            try:
                st = d.request("status", timeout_s=5.0)
                figures["status_answers"] = True
                figures["faults"] = [f["code"] for f in st.get("faults", [])]
            except OSError as err:
                figures["status_answers"] = False
                figures["status_error"] = str(err)
            figures["fault_events"] = [e.get("code") for e in d.events("fault")]
    if not opts.as_json:
        for k, v in figures.items():
            print(f"  {k:<22} {v}", flush=True)
    return figures
