"""One daemon per machine name, per HAL endpoint and per control socket: ``flock`` on lock files.

Two ``hydrotrack run`` on one computer with the same plant link would both command the valves; with
the same control socket the second would unlink and rebind the first's (issue 10, defect 10). So
before it opens the HAL or binds the socket, ``hydrotrack run`` takes an exclusive, non-blocking
``fcntl.flock`` on one lock file per thing it will own:

* ``machine-<name>.lock``       the machine name (its Zenoh key prefix, its recordings);
* ``hal-<endpoint>.lock``       the HAL endpoint (``udp:127.0.0.1:47100``, ``can:socketcan:can0``, ...;
                                 none for the in-process ``embedded`` plant);
* ``socket-<path>.lock``        the control socket path (only its holder may remove a leftover file).

The kernel drops a ``flock`` when its holder exits, however it exits (SIGKILL included), so a lock
file left behind by a crash never blocks the next start. The holder writes its pid, config file,
start time and what it locked into the file, so a refused second instance names the running one.
The files are never deleted (deleting a locked file lets a third process lock a new inode of the
same name while the first still runs).

Where: ``loop.lock_dir``, else ``$RUNTIME_DIRECTORY`` (systemd's ``RuntimeDirectory=``, i.e.
``/run/hydrotrack``), else ``/run/hydrotrack`` if it is a writable directory, else
``<tmp>/hydrotrack-locks-<uid>``.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import re
import tempfile
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

_SAFE = re.compile(r"[^A-Za-z0-9_.-]+")
_MAX_NAME = 120


class InstanceLockError(RuntimeError):
    """Another running instance holds one of our locks (the message names it)."""


def default_lock_dir(configured: str | None = None) -> Path:
    if configured:
        return Path(configured)
    runtime_dir = os.environ.get("RUNTIME_DIRECTORY")
    if runtime_dir:
        return Path(runtime_dir.split(":")[0])
    run = Path("/run/hydrotrack")
    if run.is_dir() and os.access(run, os.W_OK | os.X_OK):
        return run
    return Path(tempfile.gettempdir()) / f"hydrotrack-locks-{os.getuid()}"


def lock_name(kind: str, value: str) -> str:
    """A file name for one lock: ``<kind>-<value>.lock``, unsafe characters replaced.

    A value the replacement changed or that is too long for a file name gets a hash of itself, so
    two different values never share a lock: ``/a/b`` and ``/a_b`` both read ``a_b``, and one
    daemon's socket must not refuse another's."""
    safe = _SAFE.sub("_", value).strip("_") or "_"
    if safe != value or len(safe) > _MAX_NAME:
        safe = safe[: _MAX_NAME - 17] + "-" + hashlib.sha256(value.encode()).hexdigest()[:16]
    return f"{kind}-{safe}.lock"


def instance_keys(machine: str, hal_endpoint: str | None, socket_path: Path | str | None) -> list[tuple[str, str]]:
    """(kind, value) of every lock a daemon with these must hold."""
    keys = [("machine", machine)]
    if hal_endpoint:
        keys.append(("hal", hal_endpoint))
    if socket_path is not None:
        keys.append(("socket", os.path.abspath(os.fspath(socket_path))))
    return keys


@dataclass
class InstanceLock:
    """The locks of one running daemon; ``release()`` (or process exit) frees them."""

    directory: Path
    files: list[tuple[Path, int]] = field(default_factory=list)
    info: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def acquire(cls, directory: Path | str, keys: Iterable[tuple[str, str]], *, config: str = "") -> InstanceLock:
        """Take every lock or none: raises ``InstanceLockError`` naming the holder, or ``OSError``
        when the directory is unusable."""
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True, mode=0o750)
        keys = list(keys)
        info = {"pid": os.getpid(), "config": config, "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                "started_unix_s": round(time.time(), 3), "locks": dict(keys)}
        lock = cls(d, [], info)
        try:
            for kind, value in keys:
                lock._take(d / lock_name(kind, value), kind, value)
        except BaseException:
            lock.release()
            raise
        return lock

    def _take(self, path: Path, kind: str, value: str) -> None:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o640)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _read_holder(fd)
            os.close(fd)
            raise InstanceLockError(f"another hydrotrack daemon already holds {kind} {value!r}: "
                                    f"{_describe(holder)} (lock file {path}); stop it first") from None
        except OSError:
            os.close(fd)
            raise
        # Ours: say who we are (truncate first: a shorter record must not keep an old tail).
        os.ftruncate(fd, 0)
        os.pwrite(fd, (json.dumps(self.info) + "\n").encode(), 0)
        self.files.append((path, fd))

    def release(self) -> None:
        for _path, fd in reversed(self.files):
            try:
                os.ftruncate(fd, 0)  # the file stays (see the module docstring), its record goes
                fcntl.flock(fd, fcntl.LOCK_UN)
            except OSError:
                pass
            os.close(fd)
        self.files.clear()

    def __enter__(self) -> InstanceLock:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def _read_holder(fd: int) -> dict[str, Any]:
    try:
        text = os.pread(fd, 4096, 0).decode(errors="replace")
        obj = json.loads(text)
        return obj if isinstance(obj, dict) else {}
    except (OSError, ValueError):
        return {}


def _describe(holder: dict[str, Any]) -> str:
    if not holder:
        return "a process that has not written its record yet"
    return (f"pid {holder.get('pid', '?')}, config {holder.get('config') or '?'}, "
            f"started {holder.get('started', '?')}")
