"""Start ``hydrotrack viz`` as a separate process (``make demo``, the tests): like
``daemon.runtime.process.daemon_process``: wait for its ``listening`` line with a time-out, always
stop it (SIGTERM, then SIGKILL)."""

from __future__ import annotations

import contextlib
import json
import os
import select
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

from daemon.runtime.process import stop_process


class VizProcessError(RuntimeError):
    pass


@dataclass
class VizProcess:
    proc: subprocess.Popen
    page_url: str
    foxglove_url: str | None
    commands: bool

    @property
    def pid(self) -> int:
        return self.proc.pid


@contextlib.contextmanager
def viz_process(config: Path | str, connect: str, *, http_port: int = 0, foxglove_port: int | None = 0,
                token_file: Path | None = None, extra: Sequence[str] = (), start_timeout_s: float = 20.0,
                stop_timeout_s: float = 5.0, stderr=None) -> Iterator[VizProcess]:
    repo = Path(__file__).resolve().parents[2]
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(repo), env.get("PYTHONPATH", "")) if p)
    env.setdefault("PYTHONUNBUFFERED", "1")
    env.pop("HYDROTRACK_VIZ_TOKEN", None)  # only the token file given here
    args = [sys.executable, "-m", "daemon.cli", "viz", "--config", str(config), "--connect", connect,
            "--http-port", str(http_port)]
    args += ["--no-foxglove"] if foxglove_port is None else ["--foxglove-port", str(foxglove_port)]
    if token_file is not None:
        args += ["--token-file", str(token_file)]
    proc = subprocess.Popen([*args, *extra], stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=stderr, env=env)
    try:
        info = _wait_listening(proc, start_timeout_s)
        yield VizProcess(proc, info["page"], info.get("foxglove"), bool(info.get("commands")))
    finally:
        stop_process(proc, stop_timeout_s)
        if proc.stdout is not None:
            proc.stdout.close()


def _wait_listening(proc: subprocess.Popen, timeout_s: float) -> dict:
    assert proc.stdout is not None
    deadline = time.monotonic() + timeout_s
    fd = proc.stdout.fileno()
    buf = b""
    while time.monotonic() < deadline:
        r, _, _ = select.select([fd], [], [], 0.1)
        if r:
            chunk = os.read(fd, 4096)
            if not chunk:
                break
            buf += chunk
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                try:
                    obj = json.loads(line)
                except ValueError:
                    continue
                if isinstance(obj, dict) and obj.get("event") == "listening":
                    return obj
        elif proc.poll() is not None:
            break
    raise VizProcessError(f"hydrotrack viz did not say 'listening' within {timeout_s} s (rc {proc.poll()}); "
                          f"stdout: {buf[-500:]!r}")
